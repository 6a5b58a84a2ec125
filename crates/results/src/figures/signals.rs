//! Names and units of the signals in recorded trajectories and trials, for axis labels and titles.
//!
//! The database records signal names only (`control_trials.state_names`, `trajectories.column_names`). A column
//! name may carry its unit in brackets (`"u [rad]"`); otherwise the unit comes from the signals of moldy's plants
//! (grub: `p0`…`p3` kPa, `u_dot`, `v_dot` rad/s, `u`, `v` rad, `p0_cmd`… kPa; pendulum: `theta`, `theta_dot`,
//! `torque`) and `t` is time in seconds. The grub's `u` and `v` are the paper's bending angles θ and φ.

/// A column name split into the signal's name and the unit written in brackets after it, if any.
pub(crate) fn parse_column(column: &str) -> (&str, Option<&str>) {
    let column = column.trim();
    if let Some(open) = column.rfind('[') {
        if let Some(unit) = column[open + 1..].strip_suffix(']') {
            return (column[..open].trim_end(), Some(unit.trim()));
        }
    }
    (column, None)
}

/// The unit of signal `name`: from its brackets, else from moldy's plants; `None` when unknown.
pub(crate) fn unit_of(column: &str) -> Option<String> {
    let (name, unit) = parse_column(column);
    if let Some(unit) = unit {
        return Some(unit.to_string());
    }
    let known = match name {
        "t" | "time" | "seconds" | "solve_seconds" => "s",
        "u" | "v" | "theta" | "phi" => "rad",
        "u_dot" | "v_dot" | "theta_dot" | "phi_dot" => "rad/s",
        "torque" => "N·m",
        _ if is_pressure(name) => "kPa",
        _ => return None,
    };
    Some(known.to_string())
}

/// `p0`…, and their commands `p0_cmd`….
fn is_pressure(name: &str) -> bool {
    let name = name.strip_suffix("_cmd").unwrap_or(name);
    name.strip_prefix('p').is_some_and(|digits| !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))
}

/// The symbol a figure shows for signal `name` (θ for the grub's `u`), or the name itself.
pub(crate) fn symbol(column: &str) -> String {
    let (name, _) = parse_column(column);
    match name {
        "u" | "theta" => "θ".to_string(),
        "v" | "phi" => "φ".to_string(),
        "u_dot" | "theta_dot" => "dθ/dt".to_string(),
        "v_dot" | "phi_dot" => "dφ/dt".to_string(),
        _ => name.to_string(),
    }
}

/// "θ (u)" for a signal with a symbol of its own, else its name.
pub(crate) fn display(column: &str) -> String {
    let (name, _) = parse_column(column);
    let symbol = symbol(column);
    if symbol == name {
        symbol
    } else {
        format!("{symbol} ({name})")
    }
}

/// An axis label with its unit: "θ (u), rad"; a signal of unknown unit says so.
pub(crate) fn axis_label(column: &str) -> String {
    match unit_of(column) {
        Some(unit) => format!("{}, {unit}", display(column)),
        None => format!("{} (unit not recorded)", display(column)),
    }
}

/// "θ and φ (u, v)" for the states `["u", "v"]`: what an IAE was summed over.
pub(crate) fn describe_states(columns: &[String]) -> String {
    if columns.is_empty() {
        return "the states of interest".to_string();
    }
    let symbols: Vec<String> = columns.iter().map(|c| symbol(c)).collect();
    let names: Vec<&str> = columns.iter().map(|c| parse_column(c).0).collect();
    let listed = match symbols.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        None => unreachable!("not empty"),
    };
    if symbols.iter().zip(&names).all(|(s, n)| s == n) {
        listed
    } else {
        format!("{listed} ({})", names.join(", "))
    }
}

/// The unit all of `columns` share, "mixed units" when they differ, and "unit not recorded" when one is unknown.
pub(crate) fn common_unit(columns: &[String]) -> String {
    let units: Vec<Option<String>> = columns.iter().map(|c| unit_of(c)).collect();
    match units.first() {
        Some(Some(first)) if units.iter().all(|u| u.as_deref() == Some(first.as_str())) => first.clone(),
        _ if units.iter().any(Option::is_none) || units.is_empty() => "unit not recorded".to_string(),
        _ => "mixed units".to_string(),
    }
}

/// The index of the column named `name` (brackets ignored on both sides).
pub(crate) fn column_index(columns: &[String], name: &str) -> Option<usize> {
    let wanted = parse_column(name).0;
    columns.iter().position(|c| parse_column(c).0 == wanted)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_come_from_brackets_or_the_plants() {
        assert_eq!(parse_column("u [rad]"), ("u", Some("rad")));
        assert_eq!(unit_of("x [mm]").as_deref(), Some("mm"));
        assert_eq!(unit_of("u").as_deref(), Some("rad"));
        assert_eq!(unit_of("v_dot").as_deref(), Some("rad/s"));
        assert_eq!(unit_of("p3").as_deref(), Some("kPa"));
        assert_eq!(unit_of("p12_cmd").as_deref(), Some("kPa"));
        assert_eq!(unit_of("t").as_deref(), Some("s"));
        assert_eq!(unit_of("pressure"), None);
        assert_eq!(axis_label("u"), "θ (u), rad");
        assert_eq!(axis_label("p0_cmd"), "p0_cmd, kPa");
        assert_eq!(axis_label("z"), "z (unit not recorded)");
    }

    #[test]
    fn states_are_described_with_symbols_and_names() {
        let states = vec!["u".to_string(), "v".to_string()];
        assert_eq!(describe_states(&states), "θ and φ (u, v)");
        assert_eq!(common_unit(&states), "rad");
        let mixed = vec!["u".to_string(), "u_dot".to_string(), "p0".to_string()];
        assert_eq!(describe_states(&mixed), "θ, dθ/dt and p0 (u, u_dot, p0)");
        assert_eq!(common_unit(&mixed), "mixed units");
        assert_eq!(describe_states(&["x1".to_string()]), "x1");
        assert_eq!(common_unit(&["x1".to_string()]), "unit not recorded");
        assert_eq!(column_index(&["t".into(), "u [rad]".into()], "u"), Some(1));
    }
}
