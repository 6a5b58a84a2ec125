//! Recorded (hardware) data: a CSV with a header row or a `.npy` array, the spec naming which columns are states and
//! inputs; bad rows are rejected with the file, row and column named.

use std::path::{Path, PathBuf};

use super::error::DataError;
use super::npy;
use super::transitions::Transitions;
use crate::spec::FileSpec;

/// A recording: named columns of finite numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub file: PathBuf,
    pub columns: Vec<String>,
    /// Row-major rows × columns.
    pub data: Vec<f64>,
    /// The file line (CSV) or array row (.npy) of each row, 1-based, for messages.
    pub lines: Vec<usize>,
}

impl Recording {
    pub fn rows(&self) -> usize {
        self.data.len() / self.columns.len().max(1)
    }

    /// Reads a CSV or .npy file (by extension); `columns` names .npy columns.
    pub fn read(file: &Path, columns: Option<&[String]>) -> Result<Self, DataError> {
        let bytes =
            std::fs::read(file).map_err(|e| DataError::Read { file: file.to_path_buf(), reason: e.to_string() })?;
        let is_npy = file.extension().is_some_and(|e| e.eq_ignore_ascii_case("npy"));
        let rec = if is_npy { Self::from_npy(file, &bytes, columns)? } else { Self::from_csv(file, &bytes)? };
        if rec.rows() == 0 {
            return Err(DataError::Empty { file: file.to_path_buf() });
        }
        Ok(rec)
    }

    fn from_csv(file: &Path, bytes: &[u8]) -> Result<Self, DataError> {
        let text = std::str::from_utf8(bytes).map_err(|_| DataError::Format {
            file: file.to_path_buf(),
            reason: "not UTF-8 text (CSV expected)".into(),
        })?;
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
        let Some((_, header)) = lines.next() else { return Err(DataError::Empty { file: file.to_path_buf() }) };
        let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
        if let Some(c) = columns.iter().find(|c| c.parse::<f64>().is_ok()) {
            return Err(DataError::Format {
                file: file.to_path_buf(),
                reason: format!("the first line must be a header of column names, found the number `{c}`"),
            });
        }
        let mut data = Vec::new();
        let mut rows = Vec::new();
        for (i, line) in lines {
            let row = i + 1;
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != columns.len() {
                return Err(DataError::Ragged {
                    file: file.to_path_buf(),
                    row,
                    expected: columns.len(),
                    found: cells.len(),
                });
            }
            for (cell, name) in cells.iter().zip(&columns) {
                let cell = cell.trim();
                let v: f64 = cell.parse().map_err(|_| DataError::Cell {
                    file: file.to_path_buf(),
                    row,
                    column: name.clone(),
                    reason: format!("`{cell}` is not a number"),
                })?;
                finite(file, row, name, v)?;
                data.push(v);
            }
            rows.push(row);
        }
        Ok(Self { file: file.to_path_buf(), columns, data, lines: rows })
    }

    fn from_npy(file: &Path, bytes: &[u8], columns: Option<&[String]>) -> Result<Self, DataError> {
        let a = npy::decode(bytes).map_err(|reason| DataError::Format { file: file.to_path_buf(), reason })?;
        let Some(columns) = columns else {
            return Err(DataError::Mismatch {
                file: file.to_path_buf(),
                field: "data.columns",
                reason: format!("a .npy file has no header: list its {} column names in `data.columns`", a.cols),
            });
        };
        if columns.len() != a.cols {
            return Err(DataError::Mismatch {
                file: file.to_path_buf(),
                field: "data.columns",
                reason: format!("{} names given, the array has {} columns", columns.len(), a.cols),
            });
        }
        for (i, v) in a.data.iter().enumerate() {
            finite(file, i / a.cols + 1, &columns[i % a.cols], *v)?;
        }
        Ok(Self { file: file.to_path_buf(), columns: columns.to_vec(), lines: (1..=a.rows).collect(), data: a.data })
    }

    fn column(&self, name: &str, field: &'static str) -> Result<usize, DataError> {
        self.columns.iter().position(|c| c == name).ok_or_else(|| DataError::MissingColumn {
            file: self.file.clone(),
            column: name.to_string(),
            field,
            available: self.columns.join(", "),
        })
    }

    fn value(&self, row: usize, col: usize) -> f64 {
        self.data[row * self.columns.len() + col]
    }
}

fn finite(file: &Path, row: usize, column: &str, v: f64) -> Result<(), DataError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(DataError::Cell {
            file: file.to_path_buf(),
            row,
            column: column.to_string(),
            reason: format!("{v} is not a finite number"),
        })
    }
}

/// Transitions `stride` recorded samples ahead from `rec`, checking the columns against the plant's dimensions and
/// the time stamps against `spec.period`.
pub fn transitions(rec: &Recording, spec: &FileSpec, nx: usize, nu: usize) -> Result<Transitions, DataError> {
    let mismatch = |field: &'static str, reason: String| DataError::Mismatch { file: rec.file.clone(), field, reason };
    if spec.states.len() != nx {
        return Err(mismatch(
            "data.states",
            format!("the plant has {nx} states, {} columns are listed", spec.states.len()),
        ));
    }
    if spec.inputs.len() != nu {
        return Err(mismatch(
            "data.inputs",
            format!("the plant has {nu} inputs, {} columns are listed", spec.inputs.len()),
        ));
    }
    let sx = spec.states.iter().map(|c| rec.column(c, "data.states")).collect::<Result<Vec<_>, _>>()?;
    let su = spec.inputs.iter().map(|c| rec.column(c, "data.inputs")).collect::<Result<Vec<_>, _>>()?;
    let rows = rec.rows();
    if let Some(tc) = &spec.time_column {
        let t = rec.column(tc, "data.time_column")?;
        let mut gaps = Vec::with_capacity(rows);
        for r in 1..rows {
            let (a, b) = (rec.value(r - 1, t), rec.value(r, t));
            if b <= a {
                return Err(DataError::Cell {
                    file: rec.file.clone(),
                    row: rec.lines[r],
                    column: tc.clone(),
                    reason: format!("time does not increase ({b} after {a})"),
                });
            }
            gaps.push(b - a);
        }
        if !gaps.is_empty() {
            gaps.sort_by(f64::total_cmp);
            let median = gaps[gaps.len() / 2];
            if (median - spec.period).abs() > 0.05 * spec.period {
                return Err(mismatch(
                    "data.period",
                    format!("{} s does not match the recording's median sample period of {median} s", spec.period),
                ));
            }
        }
    }
    if rows <= spec.stride {
        return Err(mismatch(
            "data.stride",
            format!("{} rows cannot give one transition {} rows ahead", rows, spec.stride),
        ));
    }
    let n = rows - spec.stride;
    let (mut x, mut u, mut x_next) =
        (Vec::with_capacity(n * nx), Vec::with_capacity(n * nu), Vec::with_capacity(n * nx));
    for r in 0..n {
        x.extend(sx.iter().map(|&c| rec.value(r, c)));
        u.extend(su.iter().map(|&c| rec.value(r, c)));
        x_next.extend(sx.iter().map(|&c| rec.value(r + spec.stride, c)));
    }
    Ok(Transitions { nx, nu, x, u, x_next, sequential: true })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_dir::TempDir;

    fn spec(stride: usize) -> FileSpec {
        FileSpec {
            path: String::new(),
            states: vec!["w".into(), "th".into()],
            inputs: vec!["tau".into()],
            columns: None,
            time_column: Some("t".into()),
            period: 0.1,
            stride,
            target: Default::default(),
            normalization: Default::default(),
            validation_fraction: 0.2,
        }
    }

    #[test]
    fn csv_rows_become_strided_transitions() {
        let dir = TempDir::new("import");
        let p = dir.write("ok.csv", b"t,th,w,tau\n0.0,1,10,5\n0.1,2,20,6\n0.2,3,30,7\n0.3,4,40,8\n");
        let rec = Recording::read(&p, None).unwrap();
        let t = transitions(&rec, &spec(2), 2, 1).unwrap();
        assert_eq!(t.rows(), 2);
        // States in the spec's order (w, th), not the file's.
        assert_eq!(t.x, vec![10.0, 1.0, 20.0, 2.0]);
        assert_eq!(t.u, vec![5.0, 6.0]);
        assert_eq!(t.x_next, vec![30.0, 3.0, 40.0, 4.0]);
    }

    #[test]
    fn bad_files_name_file_row_and_column() {
        let dir = TempDir::new("import");
        let cases: &[(&str, &[u8], &str)] = &[
            ("nan.csv", b"t,th,w,tau\n0.0,1,2,3\n0.1,NaN,2,3\n", "row 3, column `th`: NaN is not a finite number"),
            ("inf.csv", b"t,th,w,tau\n0.0,1,inf,3\n", "row 2, column `w`: inf is not a finite number"),
            ("text.csv", b"t,th,w,tau\n0.0,1,abc,3\n", "row 2, column `w`: `abc` is not a number"),
            ("ragged.csv", b"t,th,w,tau\n0.0,1,2,3\n0.1,1,2\n", "row 3: expected 4 columns, found 3"),
            ("empty.csv", b"t,th,w,tau\n", "the file holds no data rows"),
            ("noheader.csv", b"0.0,1,2,3\n", "must be a header"),
            ("time.csv", b"t,th,w,tau\n0.0,1,2,3\n0.1,1,2,3\n0.1,1,2,3\n", "row 4, column `t`: time does not increase"),
            (
                "cols.csv",
                b"t,theta,w,tau\n0.0,1,2,3\n0.1,1,2,3\n",
                "column `th` named by `data.states` is not in the file",
            ),
            ("period.csv", b"t,th,w,tau\n0.0,1,2,3\n0.5,1,2,3\n1.0,1,2,3\n", "`data.period`: 0.1 s does not match"),
        ];
        for (name, text, expected) in cases {
            let p = dir.write(name, text);
            let err = Recording::read(&p, None).and_then(|r| transitions(&r, &spec(1), 2, 1)).unwrap_err();
            let msg = err.to_string();
            assert!(msg.contains(name) && msg.contains(expected), "{name}: {msg}");
            assert!(err.is_bad_input());
        }
        let err = Recording::read(Path::new("/no/such/file.csv"), None).unwrap_err();
        assert!(err.to_string().starts_with("read data file /no/such/file.csv"), "{err}");
    }

    #[test]
    fn npy_needs_column_names_and_checks_values() {
        let dir = TempDir::new("import");
        let bytes = npy::encode_f32(2, 4, &[0.0, 1.0, 2.0, 3.0, 0.1, 1.0, f32::NAN, 3.0]);
        let p = dir.write("rec.npy", &bytes);
        assert!(Recording::read(&p, None).unwrap_err().to_string().contains("data.columns"));
        let names: Vec<String> = ["t", "th", "w", "tau"].iter().map(|s| s.to_string()).collect();
        let err = Recording::read(&p, Some(&names)).unwrap_err().to_string();
        assert!(err.contains("row 2, column `w`: NaN"), "{err}");
        assert!(Recording::read(&p, Some(&names[..3])).unwrap_err().to_string().contains("3 names given"));
    }

    #[test]
    fn column_counts_must_match_the_plant() {
        let dir = TempDir::new("import");
        let p = dir.write("dims.csv", b"t,th,w,tau\n0.0,1,2,3\n0.1,1,2,3\n");
        let rec = Recording::read(&p, None).unwrap();
        let err = transitions(&rec, &spec(1), 8, 4).unwrap_err().to_string();
        assert!(err.contains("`data.states`: the plant has 8 states, 2 columns are listed"), "{err}");
    }
}
