//! The JSON Schema of experiment files, generated from the spec types (committed as schemas/experiment.schema.json
//! for editors; a test keeps the file in step with the types).

use super::experiment::ExperimentSpec;

/// Pretty-printed JSON Schema of `ExperimentSpec`, ending with a newline.
pub fn experiment_schema() -> String {
    let schema = schemars::schema_for!(ExperimentSpec);
    let mut text = serde_json::to_string_pretty(&schema).expect("a schema always serializes");
    text.push('\n');
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fails when the committed schema is stale; `MOLDY_UPDATE_SCHEMA=1 cargo test` rewrites it.
    #[test]
    fn committed_schema_matches_the_types() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/schemas/experiment.schema.json");
        let fresh = experiment_schema();
        if std::env::var_os("MOLDY_UPDATE_SCHEMA").is_some() {
            std::fs::write(path, &fresh).unwrap();
        }
        let committed = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            committed == fresh,
            "schemas/experiment.schema.json is stale: run `MOLDY_UPDATE_SCHEMA=1 cargo test committed_schema`"
        );
    }

    #[test]
    fn schema_rejects_unknown_keys_and_lists_plant_kinds() {
        let v: serde_json::Value = serde_json::from_str(&experiment_schema()).unwrap();
        assert_eq!(v["additionalProperties"], serde_json::Value::Bool(false));
        let text = v.to_string();
        for needle in ["\"grub\"", "\"pendulum\"", "\"delta_x\"", "\"simulate\""] {
            assert!(text.contains(needle), "schema lacks {needle}");
        }
    }
}
