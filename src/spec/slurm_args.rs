//! Which of a user's extra sbatch arguments would set an option moldy sets itself, in any spelling sbatch takes:
//! the long name (`--output FILE`, `--output=FILE`), an abbreviation of it (`--out=FILE`, as getopt accepts any
//! prefix), the short letter (`-o FILE`, `-oFILE`) or that letter after bundled flags (`-vo FILE`).

/// An sbatch option moldy passes on every job: its long name, its short letter, and the spec key that sets it
/// (none when moldy alone decides it).
struct Own {
    long: &'static str,
    short: Option<char>,
    key: Option<&'static str>,
}

const fn own(long: &'static str, short: Option<char>, key: Option<&'static str>) -> Own {
    Own { long, short, key }
}

const OWN: [Own; 13] = [
    own("array", Some('a'), None),
    own("output", Some('o'), None),
    own("error", Some('e'), None),
    own("chdir", Some('D'), None),
    own("parsable", None, None),
    own("wrap", None, None),
    own("job-name", Some('J'), None),
    own("test-only", None, None),
    own("partition", Some('p'), Some("partition")),
    own("time", Some('t'), Some("time")),
    own("cpus-per-task", Some('c'), Some("cpus_per_task")),
    own("gpus", Some('G'), Some("gpus")),
    own("mem", None, Some("mem")),
];

/// sbatch's short options that take no value, which getopt lets stand bundled before another letter.
const FLAGS: &str = "hHkOQsuvVW";

/// The option of ours that `arg` sets, if any.
fn find(arg: &str) -> Option<&'static Own> {
    if let Some(long) = arg.strip_prefix("--") {
        let name = long.split('=').next().unwrap_or_default();
        // `--` alone ends the options: nothing sbatch reads as one of ours.
        if name.is_empty() {
            return None;
        }
        return OWN.iter().find(|o| o.long.starts_with(name));
    }
    for letter in arg.strip_prefix('-')?.chars() {
        if let Some(o) = OWN.iter().find(|o| o.short == Some(letter)) {
            return Some(o);
        }
        if !FLAGS.contains(letter) {
            // A letter that takes a value: the rest of the argument is that value.
            return None;
        }
    }
    None
}

/// Why `arg` cannot be passed: it sets an option moldy sets (the message names the option and, where a spec key
/// sets it, that key).
pub(super) fn own_option(arg: &str) -> Option<String> {
    let o = find(arg)?;
    let shown = arg.split('=').next().unwrap_or(arg);
    let long = format!("--{}", o.long);
    let alias = if shown == long { String::new() } else { format!(" (`{long}`)") };
    Some(match o.key {
        Some(key) => format!("`{shown}`{alias} is set from `resources.executor.{key}`; set that key instead"),
        None => format!("`{shown}`{alias} is set by moldy for every job"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spelling_of_our_options_is_refused() {
        for arg in
            ["--output", "--output=x", "-o", "-ox", "--out=x", "--outp", "-J", "-Jname", "--job=x", "-vJ", "-QvD"]
        {
            assert!(own_option(arg).is_some(), "{arg} passed");
        }
        assert_eq!(own_option("-o").unwrap(), "`-o` (`--output`) is set by moldy for every job");
        assert_eq!(own_option("--output=f").unwrap(), "`--output` is set by moldy for every job");
        assert_eq!(own_option("--out=f").unwrap(), "`--out` (`--output`) is set by moldy for every job");
        assert_eq!(
            own_option("-t").unwrap(),
            "`-t` (`--time`) is set from `resources.executor.time`; set that key instead"
        );
        assert!(own_option("--mem=4G").unwrap().contains("resources.executor.mem"));
    }

    #[test]
    fn other_options_and_values_pass() {
        // Longer options that merely start like ours, values bundled after a letter that takes one, plain values.
        for arg in [
            "--account=lab",
            "--qos=short",
            "--mem-per-cpu=2G",
            "--gpus-per-node=1",
            "--time-min=5",
            "-Aoj",
            "-q",
            "lab",
            "--",
            "-",
        ] {
            assert_eq!(own_option(arg), None, "{arg} refused");
        }
    }
}
