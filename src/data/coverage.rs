//! How well a dataset excites the plant: per-column range, mean, and the fraction of the bounds it visits.

use std::fmt::Write as _;

use super::dataset::Table;

/// Histogram bins across each column's bounds.
const BINS: usize = 20;

#[derive(Debug, Clone, PartialEq)]
pub struct ColumnCoverage {
    pub name: String,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    /// Fraction of the `BINS` equal bins between the bounds that hold at least one sample.
    pub bins_hit: f64,
}

/// Coverage of every column of `table` against bounds `lo..hi` (one pair per column).
pub fn coverage(table: &Table, names: &[String], lo: &[f64], hi: &[f64]) -> Vec<ColumnCoverage> {
    (0..table.cols)
        .map(|c| {
            let mut hit = [false; BINS];
            let (mut min, mut max, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
            for r in 0..table.rows {
                let v = table.data[r * table.cols + c] as f64;
                min = min.min(v);
                max = max.max(v);
                sum += v;
                let span = hi[c] - lo[c];
                if span > 0.0 && v >= lo[c] && v <= hi[c] {
                    hit[(((v - lo[c]) / span) * BINS as f64).min(BINS as f64 - 1.0) as usize] = true;
                }
            }
            ColumnCoverage {
                name: names[c].clone(),
                min,
                max,
                mean: sum / table.rows.max(1) as f64,
                bins_hit: hit.iter().filter(|&&h| h).count() as f64 / BINS as f64,
            }
        })
        .collect()
}

/// An aligned table of coverages.
pub fn render(cols: &[ColumnCoverage]) -> String {
    let mut s = format!("{:<10} {:>11} {:>11} {:>11} {:>9}\n", "column", "min", "max", "mean", "coverage");
    for c in cols {
        let _ =
            writeln!(s, "{:<10} {:>11.4} {:>11.4} {:>11.4} {:>8.0}%", c.name, c.min, c.max, c.mean, 100.0 * c.bins_hit);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_counts_bins_visited() {
        // Column 0 spans its whole range; column 1 sits in one corner.
        let data: Vec<f32> = (0..100).flat_map(|i| [i as f32 / 99.0, 0.01]).collect();
        let t = Table { rows: 100, cols: 2, data };
        let c = coverage(&t, &["a".into(), "b".into()], &[0.0, 0.0], &[1.0, 1.0]);
        assert_eq!(c[0].bins_hit, 1.0);
        assert_eq!(c[1].bins_hit, 1.0 / BINS as f64);
        assert!((c[0].mean - 0.5).abs() < 1e-6);
        assert_eq!((c[0].min, c[0].max), (0.0, 1.0));
        assert!(render(&c).contains("100%"));
    }
}
