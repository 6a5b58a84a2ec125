//! The look every figure shares: one colour per loss metric (fixed for the paper's five metrics, hashed into a
//! palette for any other level), the baseline colours, the font and the sizes, and number formatting for ticks.
//!
//! Sizes are in pixels of a 1600 px wide figure (plotters' text size: DejaVu's ascent-to-descent height, about
//! 1.17 em; SVG text gets the same size less 1.24×). Printed 17.8 cm wide (a two-column paper's full width), the
//! 24 px ticks come out near 7 pt.

use std::cmp::Ordering;

use plotters::style::RGBColor;

use crate::store::ControllerKind;

/// The family every text is drawn in; `canvas` registers the bundled DejaVu Sans under this name.
pub(crate) const FONT: &str = "sans-serif";

/// Width of every figure, px.
pub(crate) const WIDTH: u32 = 1600;
pub(crate) const TITLE_PX: u32 = 36;
pub(crate) const SUBTITLE_PX: u32 = 25;
pub(crate) const PANEL_TITLE_PX: u32 = 27;
pub(crate) const AXIS_LABEL_PX: u32 = 27;
pub(crate) const TICK_PX: u32 = 24;
pub(crate) const LEGEND_PX: u32 = 23;
pub(crate) const ANNOTATION_PX: u32 = 21;
/// The column on the right of a figure that holds its legend, outside every plot.
pub(crate) const LEGEND_WIDTH: u32 = 360;
/// Data lines; reference and baseline lines are drawn one pixel thinner, thin per-trial curves at 1 px.
pub(crate) const LINE_PX: u32 = 3;

pub(crate) const WHITE: RGBColor = RGBColor(255, 255, 255);
pub(crate) const TEXT: RGBColor = RGBColor(0, 0, 0);
/// What the controllers were asked to do, and the measured truth: black, dashed for commands.
pub(crate) const REFERENCE: RGBColor = RGBColor(0, 0, 0);
/// The differential PID baseline.
pub(crate) const PID: RGBColor = RGBColor(120, 120, 120);
/// NEMPC on the plant's own equations.
pub(crate) const ANALYTICAL: RGBColor = RGBColor(60, 60, 60);
/// MPPI and CEM on the plant's own equations: dark, but told from analytical NEMPC's grey by their hue.
pub(crate) const ANALYTICAL_MPPI: RGBColor = RGBColor(110, 60, 20);
pub(crate) const ANALYTICAL_CEM: RGBColor = RGBColor(20, 90, 70);
/// The planners, where a figure of a controller study tells them apart on the same models (one level): apart from
/// the fixed metrics' colours and the baselines' greys.
const PLANNERS: [(ControllerKind, RGBColor); 3] = [
    (ControllerKind::Nempc, RGBColor(0, 114, 178)),
    (ControllerKind::Mppi, RGBColor(213, 94, 0)),
    (ControllerKind::Cem, RGBColor(0, 158, 115)),
];
/// Marks that belong to no metric (legend swatches for tuned/uniform, pruned trials).
pub(crate) const NEUTRAL: RGBColor = RGBColor(150, 150, 150);
/// The control-period line of the solve-time figure.
pub(crate) const DEADLINE: RGBColor = RGBColor(0, 0, 0);

/// The paper's loss metrics, in the order the figures list them.
const FIXED: [(&str, RGBColor); 5] = [
    ("cosine", RGBColor(214, 39, 40)),
    ("mae", RGBColor(255, 127, 14)),
    ("mse", RGBColor(31, 119, 180)),
    ("rmse", RGBColor(44, 160, 44)),
    ("smooth_l1", RGBColor(148, 103, 189)),
];

/// Other levels hash into these; none is close to a fixed metric's colour or to the greys of the baselines.
const PALETTE: [RGBColor; 8] = [
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(57, 59, 121),
    RGBColor(99, 121, 57),
    RGBColor(140, 109, 49),
    RGBColor(132, 60, 57),
];

/// Colour and whether dotted, for the channels of a command (the four pressures): greys, so that no channel reads
/// as a metric, and never dashed, which marks the commanded angles.
pub(crate) const CHANNELS: [(RGBColor, bool); 6] = [
    (RGBColor(0, 0, 0), false),
    (RGBColor(0, 0, 0), true),
    (RGBColor(135, 135, 135), false),
    (RGBColor(135, 135, 135), true),
    (RGBColor(70, 70, 70), false),
    (RGBColor(70, 70, 70), true),
];

/// What a study level is called in a figure, and the key its colour comes from: `loss=mse` is the metric `mse`;
/// a level of another factor keeps its own text.
pub(crate) fn metric_key(level: &str) -> String {
    for part in level.split([',', ';']) {
        if let Some((factor, value)) = part.split_once(['=', ':']) {
            if factor.trim().eq_ignore_ascii_case("loss") {
                return normalize(value);
            }
        }
    }
    normalize(level)
}

fn normalize(name: &str) -> String {
    name.trim().to_ascii_lowercase().replace('-', "_")
}

/// The colour of a level (through its metric), the same in every figure.
pub(crate) fn level_colour(level: &str) -> RGBColor {
    metric_colour(&metric_key(level))
}

/// The colour of metric `key` (as `metric_key` gives it).
pub(crate) fn metric_colour(key: &str) -> RGBColor {
    if let Some((_, colour)) = FIXED.iter().find(|(name, _)| *name == key) {
        return *colour;
    }
    // FNV-1a: stable across runs and platforms, unlike std's hasher.
    let hash = key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3));
    PALETTE[(hash % PALETTE.len() as u64) as usize]
}

/// The colour of a planner (of the planner an analytical baseline runs) in a controller study's figures.
pub(crate) fn planner_colour(kind: ControllerKind) -> RGBColor {
    let planner = kind.planner().unwrap_or(ControllerKind::Nempc);
    PLANNERS.iter().find(|(k, _)| *k == planner).map_or(NEUTRAL, |(_, c)| *c)
}

/// What a controller is called in a figure: `NEMPC`, `MPPI`, `CEM`, `differential PID`, `analytical MPPI`.
pub(crate) fn controller_label(kind: ControllerKind) -> &'static str {
    match kind {
        ControllerKind::Nempc => "NEMPC",
        ControllerKind::Mppi => "MPPI",
        ControllerKind::Cem => "CEM",
        ControllerKind::Pid => "differential PID",
        ControllerKind::Analytical => "analytical NEMPC",
        ControllerKind::AnalyticalMppi => "analytical MPPI",
        ControllerKind::AnalyticalCem => "analytical CEM",
    }
}

/// Orders levels as the figures list them: the paper's metrics first (alphabetically), then the rest by text.
pub(crate) fn compare_levels(a: &str, b: &str) -> Ordering {
    let rank = |level: &str| {
        let key = metric_key(level);
        (FIXED.iter().position(|(name, _)| *name == key).unwrap_or(FIXED.len()), key)
    };
    rank(a).cmp(&rank(b)).then_with(|| a.cmp(b))
}

/// `colour` blended towards white by `amount` (0: unchanged, 1: white).
pub(crate) fn tint(colour: RGBColor, amount: f64) -> RGBColor {
    let mix = |c: u8| (f64::from(c) + (255.0 - f64::from(c)) * amount.clamp(0.0, 1.0)).round() as u8;
    RGBColor(mix(colour.0), mix(colour.1), mix(colour.2))
}

/// A number for a tick or an annotation: at most four significant digits, no trailing zeros, scientific notation
/// only for very small or very large magnitudes.
pub(crate) fn fmt_number(v: f64) -> String {
    if !v.is_finite() {
        return "–".to_string();
    }
    let magnitude = v.abs();
    if magnitude < 1e-12 {
        return "0".to_string();
    }
    if !(1e-3..1e5).contains(&magnitude) {
        let text = format!("{v:.2e}");
        let (mantissa, exponent) = text.split_once('e').unwrap_or((&text, "0"));
        return format!("{}e{exponent}", trim_zeros(mantissa));
    }
    let decimals = (3 - magnitude.log10().floor() as i32).max(0) as usize;
    trim_zeros(&format!("{v:.decimals$}")).to_string()
}

fn trim_zeros(text: &str) -> &str {
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.')
    } else {
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_metrics_have_fixed_distinct_colours_and_others_hash_stably() {
        let colours: Vec<RGBColor> = ["loss=cosine", "loss=mae", "loss=mse", "loss=rmse", "loss=smooth_l1"]
            .iter()
            .map(|l| level_colour(l))
            .collect();
        for (i, a) in colours.iter().enumerate() {
            for b in &colours[i + 1..] {
                assert_ne!(a, b);
            }
        }
        assert_eq!(level_colour("loss=mse"), RGBColor(31, 119, 180));
        assert_eq!(level_colour("MSE"), level_colour("loss: mse"));
        assert_eq!(level_colour("loss=smooth-l1"), level_colour("smooth_l1"));
        let other = level_colour("loss=huber");
        assert_eq!(other, level_colour("loss=huber"));
        assert!(PALETTE.contains(&other));
        assert!(!colours.contains(&other));
        assert_eq!(metric_key("lr=0.01"), "lr=0.01");
    }

    #[test]
    fn planners_have_their_own_colours_apart_from_metrics_and_baselines() {
        let planners = [ControllerKind::Nempc, ControllerKind::Mppi, ControllerKind::Cem].map(planner_colour);
        let others: Vec<RGBColor> = FIXED.iter().map(|f| f.1).chain(PALETTE).collect();
        for (i, a) in planners.iter().enumerate() {
            assert!(!planners[i + 1..].contains(a) && !others.contains(a), "{a:?}");
            assert!(![PID, ANALYTICAL, ANALYTICAL_MPPI, ANALYTICAL_CEM, NEUTRAL].contains(a));
        }
        assert_eq!(planner_colour(ControllerKind::AnalyticalCem), planner_colour(ControllerKind::Cem));
        assert_eq!(controller_label(ControllerKind::AnalyticalMppi), "analytical MPPI");
    }

    #[test]
    fn levels_sort_paper_metrics_first() {
        let mut levels = vec!["loss=zeta", "loss=mse", "loss=cosine", "alpha", "loss=smooth_l1"];
        levels.sort_by(|a, b| compare_levels(a, b));
        assert_eq!(levels, ["loss=cosine", "loss=mse", "loss=smooth_l1", "alpha", "loss=zeta"]);
    }

    #[test]
    fn numbers_format_compactly() {
        assert_eq!(fmt_number(0.0), "0");
        assert_eq!(fmt_number(6905.49), "6905");
        assert_eq!(fmt_number(514.86), "514.9");
        assert_eq!(fmt_number(0.25), "0.25");
        assert_eq!(fmt_number(0.1 + 0.2), "0.3");
        assert_eq!(fmt_number(-2.0), "-2");
        assert_eq!(fmt_number(1.5e-4), "1.5e-4");
        assert_eq!(fmt_number(2.0e6), "2e6");
        assert_eq!(tint(RGBColor(0, 100, 255), 0.5), RGBColor(128, 178, 255));
    }
}
