//! Which page or endpoint a request target names: the path and its query parameters, decoded and checked, before
//! anything opens the database. A path that names nothing is `NotFound`; a parameter that is unknown, repeated or
//! malformed is `BadRequest`, with a sentence that says which.

use crate::figures::FigureKind;

/// What a request asks for.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Route {
    /// `/`: experiments and runs.
    Index,
    /// `/experiment/NAME`: one experiment's tables and its figures' links.
    Experiment(String),
    /// `/experiment/NAME/figures`: every figure of the experiment, one below the other.
    Figures(String),
    /// `/figure/NAME/KIND.svg`: one figure, drawn now from the database.
    Figure { experiment: String, kind: FigureKind },
    /// `/api/…`: the JSON of a `moldy query`.
    Api(Api),
    /// `/api/version`: a token that changes whenever a run writes, for the pages' refresh.
    Version,
    /// `/assets/NAME`: the embedded style sheet or script.
    Asset(&'static str),
}

/// The JSON endpoints; each names the `moldy query` it mirrors.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Api {
    /// `moldy query sql` over the experiments (see `api::EXPERIMENTS`).
    Experiments,
    /// `moldy query sql` over where each run ran (see `api::PROVENANCE`).
    Provenance,
    Runs {
        experiment: Option<String>,
    },
    Iae {
        experiment: Option<String>,
    },
    Compare {
        experiment: Option<String>,
        reference: Option<String>,
        alpha: f64,
        paired: bool,
        all_pairs: bool,
    },
    Models {
        experiment: Option<String>,
    },
    Tuning {
        experiment: Option<String>,
    },
    /// `moldy query sql` over every tuning trial of the experiment (see `api::trials_sql`).
    Trials {
        experiment: Option<String>,
    },
    /// `moldy query sql` over the experiment's live trials (see `api::live_sql`).
    Live {
        experiment: Option<String>,
    },
    Status {
        experiment: Option<String>,
    },
}

/// Why a request target is answered without a page.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum BadTarget {
    /// 404: the path names no page, or an experiment or figure that is not recorded.
    NotFound(String),
    /// 400: a query parameter is wrong.
    BadRequest(String),
}

/// The route of request target `target` (a path with an optional `?query`).
pub(super) fn route(target: &str) -> Result<Route, BadTarget> {
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let segments: Vec<String> =
        path.trim_start_matches('/').split('/').map(decode).collect::<Result<_, _>>().map_err(BadTarget::BadRequest)?;
    let segments: Vec<&str> = segments.iter().map(String::as_str).collect();
    let params = Params::parse(query)?;
    let page = |route: Route| params.none_but(&[]).map(|()| route);
    match segments.as_slice() {
        [""] => page(Route::Index),
        ["experiment", name] if !name.is_empty() => page(Route::Experiment(name.to_string())),
        ["experiment", name, "figures"] if !name.is_empty() => page(Route::Figures(name.to_string())),
        ["figure", name, file] if !name.is_empty() => {
            let kind = file.strip_suffix(".svg").and_then(|k| k.parse::<FigureKind>().ok());
            let kind =
                kind.ok_or_else(|| BadTarget::NotFound(format!("no figure `{file}` (known: {})", known_svgs())))?;
            page(Route::Figure { experiment: name.to_string(), kind })
        }
        ["assets", file] => {
            let asset = super::assets::asset(file).ok_or_else(|| BadTarget::NotFound(format!("no asset `{file}`")))?;
            page(Route::Asset(asset.name))
        }
        // Browsers ask for it by this name on pages that name no icon (the JSON endpoints).
        ["favicon.ico"] => page(Route::Asset("favicon.svg")),
        ["api", "version"] => page(Route::Version),
        ["api", endpoint] => api(endpoint, &params).map(Route::Api),
        _ => Err(BadTarget::NotFound(format!("no page at {path}"))),
    }
}

fn known_svgs() -> String {
    FigureKind::ALL.iter().map(|k| format!("{}.svg", k.name())).collect::<Vec<_>>().join(", ")
}

/// The endpoint `name` with its parameters.
fn api(name: &str, params: &Params) -> Result<Api, BadTarget> {
    let experiment = || params.get("experiment").map(str::to_string);
    let with_experiment = |api: Api| params.none_but(&["experiment"]).map(|()| api);
    match name {
        "experiments" => params.none_but(&[]).map(|()| Api::Experiments),
        "provenance" => params.none_but(&[]).map(|()| Api::Provenance),
        "runs" => with_experiment(Api::Runs { experiment: experiment() }),
        "iae" => with_experiment(Api::Iae { experiment: experiment() }),
        "models" => with_experiment(Api::Models { experiment: experiment() }),
        "tuning" => with_experiment(Api::Tuning { experiment: experiment() }),
        "trials" => with_experiment(Api::Trials { experiment: experiment() }),
        "live" => with_experiment(Api::Live { experiment: experiment() }),
        "status" => with_experiment(Api::Status { experiment: experiment() }),
        "compare" => {
            params.none_but(&["experiment", "reference", "alpha", "paired", "all_pairs"])?;
            let alpha = match params.get("alpha") {
                None => 0.05,
                Some(text) => text.parse::<f64>().ok().filter(|a| *a > 0.0 && *a < 1.0).ok_or_else(|| {
                    BadTarget::BadRequest(format!("alpha={text}: must be a number between 0 and 1 (exclusive)"))
                })?,
            };
            Ok(Api::Compare {
                experiment: experiment(),
                reference: params.get("reference").map(str::to_string),
                alpha,
                paired: params.flag("paired")?,
                all_pairs: params.flag("all_pairs")?,
            })
        }
        _ => Err(BadTarget::NotFound(format!(
            "no endpoint /api/{name} (known: experiments, provenance, runs, iae, compare, models, tuning, trials, live, status, version)"
        ))),
    }
}

/// A query string's parameters, decoded, each name at most once.
struct Params(Vec<(String, String)>);

impl Params {
    fn parse(query: &str) -> Result<Params, BadTarget> {
        let mut pairs: Vec<(String, String)> = Vec::new();
        for part in query.split('&').filter(|p| !p.is_empty()) {
            let (name, value) = part.split_once('=').unwrap_or((part, ""));
            let (name, value) =
                (decode(name).map_err(BadTarget::BadRequest)?, decode(value).map_err(BadTarget::BadRequest)?);
            if pairs.iter().any(|(n, _)| *n == name) {
                return Err(BadTarget::BadRequest(format!("parameter `{name}` given twice")));
            }
            pairs.push((name, value));
        }
        Ok(Params(pairs))
    }

    fn get(&self, name: &str) -> Option<&str> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
    }

    /// A yes/no parameter: absent, or `true`/`false` (`1`/`0`, or the bare name for yes).
    fn flag(&self, name: &str) -> Result<bool, BadTarget> {
        match self.get(name) {
            None | Some("false") | Some("0") => Ok(false),
            Some("") | Some("true") | Some("1") => Ok(true),
            Some(other) => Err(BadTarget::BadRequest(format!("{name}={other}: expected true or false"))),
        }
    }

    /// Refuses any parameter not in `known`.
    fn none_but(&self, known: &[&str]) -> Result<(), BadTarget> {
        match self.0.iter().find(|(n, _)| !known.contains(&n.as_str())) {
            None => Ok(()),
            Some((name, _)) if known.is_empty() => Err(BadTarget::BadRequest(format!("unknown parameter `{name}`"))),
            Some((name, _)) => {
                Err(BadTarget::BadRequest(format!("unknown parameter `{name}` (known: {})", known.join(", "))))
            }
        }
    }
}

/// `text` with its `%XX` escapes and `+` (a space, in a form's query) decoded; it must be UTF-8 afterwards.
fn decode(text: &str) -> Result<String, String> {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'%' => {
                let hex = bytes.get(i + 1..i + 3).and_then(|h| std::str::from_utf8(h).ok());
                let byte = hex.and_then(|h| u8::from_str_radix(h, 16).ok());
                out.push(byte.ok_or_else(|| format!("`{text}`: a `%` not followed by two hex digits"))?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            b => {
                out.push(b);
                i += 1;
            }
        }
    }
    String::from_utf8(out).map_err(|_| format!("`{text}`: not UTF-8 once decoded"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pages_and_endpoints_by_path() {
        assert_eq!(route("/"), Ok(Route::Index));
        assert_eq!(route("/experiment/loss_study"), Ok(Route::Experiment("loss_study".into())));
        assert_eq!(route("/experiment/a%20b"), Ok(Route::Experiment("a b".into())));
        assert_eq!(route("/experiment/q/figures"), Ok(Route::Figures("q".into())));
        assert_eq!(
            route("/figure/q/solve_time.svg"),
            Ok(Route::Figure { experiment: "q".into(), kind: FigureKind::SolveTime })
        );
        assert_eq!(route("/api/iae?experiment=q"), Ok(Route::Api(Api::Iae { experiment: Some("q".into()) })));
        assert_eq!(route("/api/runs"), Ok(Route::Api(Api::Runs { experiment: None })));
        assert_eq!(
            route("/api/compare?experiment=q&alpha=0.1&paired&all_pairs=false&reference=mse%2Ftuned"),
            Ok(Route::Api(Api::Compare {
                experiment: Some("q".into()),
                reference: Some("mse/tuned".into()),
                alpha: 0.1,
                paired: true,
                all_pairs: false,
            }))
        );
        assert_eq!(route("/assets/refresh.js"), Ok(Route::Asset("refresh.js")));
        assert_eq!(route("/favicon.ico"), Ok(Route::Asset("favicon.svg")));
    }

    #[test]
    fn unknown_paths_are_not_found_and_bad_parameters_bad_requests() {
        let not_found = |t: &str| matches!(route(t), Err(BadTarget::NotFound(_)));
        for target in ["/nope", "/experiment", "/experiment/", "/experiment/a/b/c", "/api/nope", "/figure/q/x.svg"] {
            assert!(not_found(target), "{target}: {:?}", route(target));
        }
        assert!(not_found("/figure/q/tracking.png"));
        assert!(not_found("/assets/../Cargo.toml"));
        let bad = |t: &str| match route(t) {
            Err(BadTarget::BadRequest(m)) => m,
            other => panic!("{t}: {other:?}"),
        };
        assert_eq!(bad("/api/iae?experimnt=q"), "unknown parameter `experimnt` (known: experiment)");
        assert_eq!(bad("/api/iae?experiment=a&experiment=b"), "parameter `experiment` given twice");
        assert!(bad("/api/compare?alpha=2").starts_with("alpha=2: must be a number between 0 and 1"));
        assert!(bad("/api/compare?alpha=nan").starts_with("alpha=nan"));
        assert_eq!(bad("/api/compare?paired=maybe"), "paired=maybe: expected true or false");
        assert_eq!(bad("/?x=1"), "unknown parameter `x`");
        assert!(bad("/experiment/%zz").contains("two hex digits"));
        assert!(bad("/experiment/%ff").contains("not UTF-8"));
    }
}
