//! The commented template `moldy init` writes: every key of an experiment file with its default, so that users
//! read the defaults where they write their own. The tests below keep it honest: it parses, passes every check,
//! holds the defaults of the `Default` impls, and names every key of the schema.

/// The template, with `__NAME__` where the experiment's name goes.
const TEMPLATE: &str = include_str!("template.yaml");

/// The template for an experiment called `name`. The name is not checked here: load the text to check it.
pub fn template(name: &str) -> String {
    TEMPLATE.replace("__NAME__", name)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;
    use std::path::Path;

    use super::*;
    use crate::spec::{
        AshaSpec, ControlSpec, DataSpec, ExperimentSpec, GrubSpec, PlantSpec, ResourcesSpec, SamplerSpec,
        SchedulerSpec, SimulateSpec, SpecSource, StudySpec, TpeSpec, TrainSpec, ValidateSpec,
    };

    fn load(text: String) -> ExperimentSpec {
        let source = SpecSource::from_text(Path::new("demo.yaml"), text);
        source.load().unwrap_or_else(|e| panic!("the template does not load: {e}"))
    }

    /// The template with its optional sections (`#key:` lines and the `#  …` lines under them) uncommented.
    fn uncommented(text: &str) -> String {
        text.lines()
            .map(|line| match line.strip_prefix('#') {
                Some(rest) if rest.starts_with("  ") || rest.starts_with(|c: char| c.is_ascii_alphabetic()) => rest,
                _ => line,
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_template_loads_with_the_defaults_of_every_section() {
        let spec = load(template("demo"));
        let expected = ExperimentSpec {
            name: "demo".into(),
            description: String::new(),
            seed: 0,
            plant: PlantSpec::Grub(GrubSpec::default()),
            data: DataSpec::Simulate(SimulateSpec {
                generator: Default::default(),
                samples: 20000,
                dt: 0.01,
                substeps: 1,
                target: Default::default(),
                normalization: Default::default(),
                validation_fraction: 0.2,
            }),
            study: None,
            figures: ["tracking", "open_loop", "training_curves", "solve_time"].map(String::from).to_vec(),
            tune: None,
            train: TrainSpec::default(),
            validate: ValidateSpec::default(),
            control: ControlSpec::default(),
            schedule: Default::default(),
            live: Default::default(),
            emulator: Default::default(),
            resources: ResourcesSpec::default(),
        };
        assert_eq!(spec, expected);
    }

    #[test]
    fn the_optional_sections_load_once_uncommented_with_their_defaults() {
        let spec = load(uncommented(&template("demo")));
        let study = spec.study.expect("the study section");
        let defaults: StudySpec = serde_yaml::from_str("levels: [mse, smooth_l1]").unwrap();
        assert_eq!(study, defaults);
        let tune = spec.tune.expect("the tune section");
        assert_eq!(tune.sampler, SamplerSpec::Tpe(TpeSpec::default()));
        assert_eq!(tune.scheduler, SchedulerSpec::Asha(AshaSpec::default()));
        assert_eq!(tune.objective, Default::default());
        assert_eq!(tune.space.len(), 5);
    }

    #[test]
    fn the_template_names_every_key_of_the_schema() {
        fn keys(v: &serde_json::Value, out: &mut BTreeSet<String>) {
            match v {
                serde_json::Value::Object(map) => {
                    if let Some(serde_json::Value::Object(props)) = map.get("properties") {
                        out.extend(props.keys().cloned());
                    }
                    map.values().for_each(|v| keys(v, out));
                }
                serde_json::Value::Array(items) => items.iter().for_each(|v| keys(v, out)),
                _ => {}
            }
        }
        let schema: serde_json::Value = serde_json::from_str(&crate::spec::experiment_schema()).unwrap();
        let mut all = BTreeSet::new();
        keys(&schema, &mut all);
        assert!(all.len() > 60, "too few keys found: {all:?}");
        // Capitalized names are Rust variants in the schema (`Cuda`), not keys of the file.
        let keys_of_the_file = all.iter().filter(|k| k.starts_with(|c: char| c.is_ascii_lowercase()));
        let missing: Vec<&String> = keys_of_the_file.filter(|k| !TEMPLATE.contains(&format!("{k}:"))).collect();
        assert!(missing.is_empty(), "keys the template does not mention: {missing:?}");
    }
}
