//! Fuzz tests of the main crate's readers (the spec loader, the checkpoint and model-card loader) on stable Rust,
//! through `moldy-fuzzkit`: `MOLDY_FUZZ_CASES=N cargo test --test fuzz` runs N cases each. A binary of its own,
//! apart from `tests/integration/`: fuzzkit's allocator and watchdog hold for the whole binary they are linked
//! into, and a find (an allocation over 1 GiB refused, a hung case) aborts that process, which must end only the
//! fuzzing.

mod spec_loader {
    //! The spec loader (`SpecSource::from_bytes` then `load`, as `moldy validate` runs it) on mutated shipped specs,
    //! random bytes, random YAML trees made of the spec's real keys, and `--set` overrides of those keys. Each case
    //! must end (no panic, bounded time and memory) with a spec or errors that each carry a location in the text,
    //! name the `--set`, or give a file-level reason.

    use std::path::Path;

    use moldy::spec::{Origin, Override, SpecError, SpecErrors, SpecSource};
    use moldy_fuzzkit::proptest::prelude::*;
    use moldy_fuzzkit::proptest::test_runner::TestCaseError;
    use serde_yaml::Value;

    const FILE: &str = "fuzz.yaml";

    fn shipped() -> Vec<Vec<u8>> {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments");
        let mut specs: Vec<Vec<u8>> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
            .map(|p| std::fs::read(p).unwrap())
            .collect();
        specs.sort();
        assert!(specs.len() >= 3, "the shipped experiments are the fixtures");
        specs
    }

    /// Every property name and enum string of the spec's JSON Schema: the words a spec is made of.
    fn words() -> Vec<String> {
        fn walk(v: &serde_json::Value, out: &mut std::collections::BTreeSet<String>) {
            match v {
                serde_json::Value::Object(m) => {
                    for (k, x) in m {
                        if k == "properties" {
                            if let Some(props) = x.as_object() {
                                out.extend(props.keys().cloned());
                            }
                        }
                        if k == "enum" || k == "const" {
                            for s in x.as_array().into_iter().flatten().chain(std::iter::once(x)) {
                                if let Some(s) = s.as_str() {
                                    out.insert(s.to_string());
                                }
                            }
                        }
                        walk(x, out);
                    }
                }
                serde_json::Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
                _ => {}
            }
        }
        let schema: serde_json::Value = serde_json::from_str(&moldy::spec::experiment_schema()).unwrap();
        let mut out = std::collections::BTreeSet::new();
        walk(&schema, &mut out);
        assert!(out.contains("hidden_nodes") && out.contains("pendulum"), "the schema names the spec's keys");
        out.into_iter().collect()
    }

    /// Checks one outcome: errors are never empty, and each says where (line:col inside the text, or the `--set`)
    /// or why the file as a whole is refused.
    fn located(text: &[u8], outcome: Result<(), SpecErrors>) -> Result<(), TestCaseError> {
        let Err(errors) = outcome else { return Ok(()) };
        prop_assert!(!errors.0.is_empty(), "refused with no error at all");
        let lines = 1 + text.iter().filter(|&&b| b == b'\n').count();
        for e in &errors.0 {
            let shown = e.to_string();
            match e {
                SpecError::Invalid { origin: Origin::File { file, location }, .. } => {
                    prop_assert_eq!(file.as_path(), Path::new(FILE));
                    prop_assert!(
                        location.line >= 1 && location.column >= 1 && location.line <= lines,
                        "{shown}: line {} of {lines}",
                        location.line
                    );
                    let prefix = format!("{FILE}:{}:{}: ", location.line, location.column);
                    prop_assert!(shown.starts_with(&prefix), "{shown} does not start with {prefix}");
                }
                SpecError::Invalid { origin: Origin::Override(raw), .. } => {
                    let prefix = format!("--set {raw}: ");
                    prop_assert!(shown.starts_with(&prefix), "{shown}")
                }
                SpecError::Invalid { origin: Origin::Flag(_), .. } => prop_assert!(false, "no flags here: {shown}"),
                SpecError::Read { reason, .. } => prop_assert!(!reason.is_empty()),
                SpecError::BadOverride { raw, message } => prop_assert!(!raw.is_empty() && !message.is_empty()),
            }
        }
        Ok(())
    }

    fn load_bytes(bytes: &[u8], overrides: Vec<Override>) -> Result<(), SpecErrors> {
        let source = SpecSource::from_bytes(Path::new(FILE), bytes.to_vec())?.with_overrides(overrides);
        source.load().map(|_| ())
    }

    /// The memory a case may hold: the YAML parsers keep a few hundred bytes per node, and a node takes two bytes.
    fn budget(len: usize) -> usize {
        (16 << 20) + 1024 * len
    }

    #[test]
    fn spec_loader_on_mutated_and_random_bytes() {
        let strategy = prop_oneof![
            4 => moldy_fuzzkit::mutations(shipped()),
            1 => prop::collection::vec(any::<u8>(), 0..512),
            // Structure characters only: nesting, flow and block indicators, anchors and aliases.
            1 => prop::collection::vec(prop::sample::select(b"[]{}:-, \n&*!|>?'\"#ab1".to_vec()), 0..2048),
        ];
        moldy_fuzzkit::fuzz(
            "spec_loader_bytes",
            1500,
            strategy,
            |b| budget(b.len()),
            |bytes| located(bytes, load_bytes(bytes, Vec::new())),
        );
    }

    /// A YAML tree of mappings (keys from the spec's words), sequences and scalars (the words, numbers at their
    /// extremes, NaN and infinities, booleans, null).
    fn tree(words: Vec<String>) -> impl Strategy<Value = Value> {
        let word = prop::sample::select(words);
        let leaf = prop_oneof![
            word.clone().prop_map(Value::String),
            any::<i64>().prop_map(|n| Value::Number(n.into())),
            prop_oneof![Just(0u64), Just(1), Just(2), Just(u64::MAX), 0u64..100].prop_map(|n| Value::Number(n.into())),
            prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(-1.0), Just(1e300), Just(0.5), any::<f64>()]
                .prop_map(|x| Value::Number(x.into())),
            any::<bool>().prop_map(Value::Bool),
            Just(Value::Null),
        ];
        leaf.prop_recursive(6, 96, 8, move |inner| {
            prop_oneof![
                prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Sequence),
                prop::collection::vec((word.clone(), inner), 0..8)
                    .prop_map(|kv| Value::Mapping(kv.into_iter().map(|(k, v)| (Value::String(k), v)).collect())),
            ]
        })
    }

    #[test]
    fn spec_loader_on_trees_of_spec_keys() {
        let words = words();
        // The top level is a mapping with the sections a spec has, so cases reach the sections' own checks.
        let sections = ["name", "plant", "data", "train", "tune", "study", "control", "schedule", "live", "emulator"];
        let top = prop::collection::vec((prop::sample::select(sections.to_vec()), tree(words)), 0..8).prop_map(|kv| {
            let map = kv.into_iter().map(|(k, v)| (Value::String(k.into()), v)).collect();
            serde_yaml::to_string(&Value::Mapping(map)).unwrap().into_bytes()
        });
        moldy_fuzzkit::fuzz(
            "spec_loader_trees",
            1500,
            top,
            |b| budget(b.len()),
            |bytes| located(bytes, load_bytes(bytes, Vec::new())),
        );
    }

    #[test]
    fn spec_loader_with_overrides_of_spec_keys() {
        let words = words();
        let segment =
            prop_oneof![4 => prop::sample::select(words.clone()), 1 => (0u32..12).prop_map(|i| i.to_string())];
        let path = prop::collection::vec(segment, 1..5).prop_map(|p| p.join("."));
        let set = (path, tree(words)).prop_map(|(path, value)| {
            let text = serde_yaml::to_string(&value).unwrap();
            // As a user writes it on one line: flow style through JSON, which YAML reads.
            let flat = serde_json::to_string(&value).unwrap_or_else(|_| text.trim().to_string());
            format!("{path}={flat}")
        });
        let cases = (prop::sample::select(shipped()), prop::collection::vec(set, 1..4));
        moldy_fuzzkit::fuzz(
            "spec_loader_overrides",
            1000,
            cases,
            |(b, _)| budget(b.len()),
            |(bytes, sets)| {
                let overrides: Result<Vec<_>, _> = sets.iter().map(|raw| Override::parse(raw)).collect();
                let outcome = overrides.map_err(SpecErrors::from).and_then(|o| load_bytes(bytes, o));
                located(bytes, outcome)
            },
        );
    }
}

mod checkpoint {
    //! The checkpoint and model-card loader (`read_checkpoint`, which `open_checkpoint` and every loader run) on
    //! mutated real checkpoints (saved through the crate's own `save_checkpoint`) and on structured checkpoints
    //! written here, whose cards are generated with known faults (sizes, normalizers, bounds, activation, tensors,
    //! metadata). Each case must end without a panic in bounded memory; a structured case is refused exactly when
    //! it holds a fault, naming the key or tensor at fault, and a valid card round-trips through `save_checkpoint`
    //! and steps the fused rollout.

    use std::path::Path;
    use std::sync::atomic::{AtomicUsize, Ordering};

    use moldy::control::{LearnedRollout, RolloutModel};
    use moldy::data::{Normalizer, Normalizers};
    use moldy::model::{read_checkpoint, save_checkpoint, LearnedModel, ModelCard, ModelError, Network, PlantSignals};
    use moldy::spec::{Activation, Init, Normalization, Target};
    use moldy_fuzzkit::proptest::prelude::*;
    use moldy_fuzzkit::proptest::test_runner::TestCaseError;

    const FILE: &str = "fuzz.safetensors";

    /// Memory a case may hold: the parsed header (a few times its text) and the layers (twice the data).
    fn budget(len: usize) -> usize {
        (8 << 20) + 32 * len
    }

    /// A directory for the checkpoints a test writes, removed when dropped.
    fn scratch(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new().prefix(&format!("moldy-fuzz-{name}-")).tempdir().expect("a scratch directory")
    }

    fn names(prefix: &str, n: usize) -> Vec<String> {
        (0..n).map(|i| format!("{prefix}{i}")).collect()
    }

    /// A real checkpoint of `sizes` (states `x…`, inputs `u…`), saved by the crate.
    fn saved(sizes: &[usize], dropout: f64, activation: Activation) -> Vec<u8> {
        let (n_in, nx) = (sizes[0], *sizes.last().unwrap());
        let norm = |n: usize| Normalizer {
            method: Normalization::Standard,
            offset: (0..n).map(|i| 0.1 * i as f64).collect(),
            scale: (0..n).map(|i| 1.0 + 0.5 * i as f64).collect(),
        };
        let card = ModelCard {
            format: moldy::model::CHECKPOINT_FORMAT.into(),
            sizes: sizes.to_vec(),
            activation,
            dropout,
            target: Target::DeltaX,
            dt: 0.01,
            plant: "fuzz".into(),
            state_names: names("x", nx),
            input_names: names("u", n_in - nx),
            normalizers: Normalizers { inputs: norm(n_in), targets: norm(nx) },
            x_min: vec![-3.0; nx],
            x_max: vec![3.0; nx],
            u_min: vec![-1.0; n_in - nx],
            u_max: vec![1.0; n_in - nx],
            seed: 7,
            best_epoch: Some(3),
            best_val_loss: 0.25,
            dataset_key: "k".into(),
            spec_hash: "h".into(),
            moldy_version: "fuzz".into(),
            state_units: vec!["rad".into(); nx],
            input_units: vec![],
            wraps: vec![false; nx],
        };
        let net = Network::new(sizes, activation, dropout, Init::XavierUniform, &[1], tch::Device::Cpu);
        let dir = scratch("fixture");
        let path = dir.path().join(format!("{sizes:?}-{dropout}.safetensors"));
        save_checkpoint(&path, &net, 0, &card).unwrap();
        std::fs::read(&path).unwrap()
    }

    /// A loaded model steps, on the fused kernel where it applies and on libtorch: nothing the loader accepts may
    /// panic further on.
    fn steps(card: ModelCard, layers: &[(Vec<f32>, Vec<f32>)]) -> Result<(), TestCaseError> {
        let sizes = card.sizes.clone();
        let (weights, biases) = sizes
            .windows(2)
            .zip(layers)
            .map(|(io, (w, b))| {
                let (i, o) = (io[0] as i64, io[1] as i64);
                (tch::Tensor::from_slice(w).view([1, i, o]), tch::Tensor::from_slice(b).view([1, 1, o]))
            })
            .unzip();
        let net = Network::from_tensors(sizes, card.activation, card.dropout, weights, biases);
        let (nx, nu) = (card.state_names.len() as i64, card.input_names.len() as i64);
        let model = LearnedModel::new(net, vec![card]).map_err(|e| TestCaseError::fail(e.to_string()))?;
        for kernel in [moldy::control::RolloutKernel::Auto, moldy::control::RolloutKernel::Libtorch] {
            let model = LearnedModel::new(model.network.select(&[0]), model.cards.clone()).unwrap();
            let rollout = LearnedRollout::with(model, kernel, moldy::spec::RolloutPrecision::F32);
            let opts = (tch::Kind::Float, tch::Device::Cpu);
            let out = rollout.rollout(&tch::Tensor::ones([1, 5, nx], opts), &tch::Tensor::ones([1, 5, 3, nu], opts));
            prop_assert_eq!(out.size(), vec![1, 5, 3, nx]);
        }
        Ok(())
    }

    #[test]
    fn checkpoint_loader_on_mutated_real_checkpoints() {
        let fixtures = vec![
            saved(&[5, 8, 3], 0.0, Activation::Tanh),
            saved(&[3, 6, 4, 2], 0.2, Activation::Relu),
            saved(&[2, 5, 1], 0.0, Activation::LeakyRelu),
        ];
        let (accepted, stepped) = (AtomicUsize::new(0), AtomicUsize::new(0));
        moldy_fuzzkit::fuzz(
            "checkpoint_mutated",
            20_000,
            moldy_fuzzkit::mutations(fixtures),
            |b| budget(b.len()),
            |bytes| {
                match read_checkpoint(Path::new(FILE), bytes) {
                    Ok((card, layers)) => {
                        accepted.fetch_add(1, Ordering::Relaxed);
                        let plant = PlantSignals {
                            plant: "fuzz".into(),
                            states: card.state_names.clone(),
                            inputs: card.input_names.clone(),
                        };
                        prop_assert!(card.check().is_ok() && card.check_plant(&plant).is_ok());
                        // Most accepted mutations changed a weight; one in eight is stepped (libtorch is slow to start).
                        if bytes.iter().fold(0u8, |a, b| a.wrapping_add(*b)) % 8 == 0 {
                            stepped.fetch_add(1, Ordering::Relaxed);
                            steps(card, &layers)?;
                        }
                    }
                    Err(e) => {
                        let prefix = format!("load checkpoint {FILE}: ");
                        prop_assert!(e.to_string().starts_with(&prefix), "{}", e);
                    }
                }
                Ok(())
            },
        );
        // Edits of the weights' bytes leave a valid checkpoint: some cases must reach the stepping.
        let (accepted, stepped) = (accepted.into_inner(), stepped.into_inner());
        eprintln!("checkpoint_mutated: {accepted} accepted, {stepped} stepped");
        assert!(stepped > 0 && accepted < moldy_fuzzkit::cases(20_000) as usize, "{accepted} accepted");
    }

    /// One fault a generated checkpoint may hold.
    #[derive(Debug, Clone)]
    enum Fault {
        SizesEmpty,
        SizesOne,
        SizesZero(prop::sample::Index),
        /// The first layer one column wider than the card's states and inputs (its tensors agree with the sizes).
        FirstWider,
        LastWider,
        /// A hidden width far beyond the tensors the file holds.
        Huge,
        /// Widths whose tensors' size overflows.
        Overflow,
        NoStates,
        /// One of the four normalizer lists one entry short (`false`) or long.
        NormLength(usize, bool),
        /// A normalizer value that is not a finite number (or, in a scale, not positive).
        NormValue(usize, prop::sample::Index, &'static str),
        /// One of x_min, x_max, u_min, u_max one entry short or long (an empty list where it had one).
        BoundsLength(usize, bool),
        /// A lower bound at or above its upper one.
        BoundsOrder(bool, prop::sample::Index, bool),
        BoundsValue(usize, prop::sample::Index, &'static str),
        Dropout(&'static str),
        Activation(&'static str),
        Dt(&'static str),
        Format,
        Wraps,
        Units,
        TensorMissing(prop::sample::Index, bool),
        TensorExtra,
        TensorShape(prop::sample::Index),
        TensorDtype(prop::sample::Index),
        TensorNan(prop::sample::Index, prop::sample::Index),
        TensorOutside(prop::sample::Index),
        MetadataSizes,
    }

    fn fault() -> impl Strategy<Value = Fault> {
        use Fault::*;
        let index = any::<prop::sample::Index>;
        let not_a_number = prop::sample::select(vec!["null", "1e999", "\"1\"", "[]", "true"]);
        let not_a_scale = prop::sample::select(vec!["0", "-1", "-0.0", "null", "1e999"]);
        prop_oneof![
            Just(SizesEmpty),
            Just(SizesOne),
            index().prop_map(SizesZero),
            Just(FirstWider),
            Just(LastWider),
            Just(Huge),
            Just(Overflow),
            Just(NoStates),
            (0..4usize, any::<bool>()).prop_map(|(w, l)| NormLength(w, l)),
            (0..4usize, index(), not_a_number.clone(), not_a_scale).prop_map(|(w, i, a, b)| NormValue(
                w,
                i,
                if w % 2 == 1 { b } else { a }
            )),
            (0..4usize, any::<bool>()).prop_map(|(w, l)| BoundsLength(w, l)),
            (any::<bool>(), index(), any::<bool>()).prop_map(|(x, i, eq)| BoundsOrder(x, i, eq)),
            (0..4usize, index(), not_a_number).prop_map(|(w, i, t)| BoundsValue(w, i, t)),
            prop::sample::select(vec!["1", "1.5", "-0.1", "null", "\"0.2\""]).prop_map(Dropout),
            prop::sample::select(vec!["\"relux\"", "\"ReLU\"", "3", "null", "\"\""]).prop_map(Activation),
            prop::sample::select(vec!["0", "-0.01", "null", "1e999"]).prop_map(Dt),
            Just(Format),
            Just(Wraps),
            Just(Units),
            (index(), any::<bool>()).prop_map(|(i, w)| TensorMissing(i, w)),
            Just(TensorExtra),
            index().prop_map(TensorShape),
            index().prop_map(TensorDtype),
            (index(), index()).prop_map(|(l, i)| TensorNan(l, i)),
            index().prop_map(TensorOutside),
            Just(MetadataSizes),
        ]
    }

    /// A generated checkpoint: a consistent architecture and the faults to write into it.
    #[derive(Debug, Clone)]
    struct Case {
        nx: usize,
        nu: usize,
        hidden: Vec<usize>,
        dropout: bool,
        activation: usize,
        optional: (bool, bool, bool),
        faults: Vec<Fault>,
        seed: u64,
    }

    fn case() -> impl Strategy<Value = Case> {
        (
            1..5usize,
            0..4usize,
            prop::collection::vec(1..10usize, 1..4),
            any::<bool>(),
            0..4usize,
            any::<(bool, bool, bool)>(),
            prop_oneof![2 => Just(Vec::new()), 5 => prop::collection::vec(fault(), 1..2), 1 => prop::collection::vec(fault(), 2..4)],
            any::<u64>(),
        )
            .prop_map(|(nx, nu, hidden, dropout, activation, optional, faults, seed)| Case {
                nx,
                nu,
                hidden,
                dropout,
                activation,
                optional,
                faults,
                seed,
            })
    }

    /// Numbers from a seed (the case's own, so a shrunk case keeps its values).
    struct Draw(u64);

    impl Draw {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// JSON text of a list of numbers.
    fn list(v: &[String]) -> String {
        format!("[{}]", v.join(","))
    }

    fn numbers(v: &[f64]) -> Vec<String> {
        v.iter().map(|x| format!("{x:?}")).collect()
    }

    /// What the file is made of, and what the loader should find: the layers `[in, out]` it must return and the key
    /// or tensor it must name when the case holds exactly one fault.
    struct Written {
        bytes: Vec<u8>,
        layers: Vec<(Vec<f32>, Vec<f32>)>,
        blame: Option<String>,
    }

    /// Writes `case` as a safetensors file by hand (not through the crate's writer, so the loader is checked
    /// against an independent writer).
    fn write(case: &Case) -> Written {
        use Fault::*;
        let (nx, nu) = (case.nx, case.nu);
        let has = |f: fn(&Fault) -> bool| case.faults.iter().any(f);
        let mut draw = Draw(case.seed);
        let mut sizes = vec![nx + nu];
        sizes.extend(&case.hidden);
        sizes.push(nx);
        let mut blame: Vec<String> = Vec::new();
        for f in &case.faults {
            match f {
                SizesEmpty => sizes.clear(),
                SizesOne => sizes.truncate(1),
                SizesZero(i) if !sizes.is_empty() => {
                    let i = i.index(sizes.len());
                    sizes[i] = 0;
                }
                // Set, not incremented: after a zeroed width an increment could restore the right one.
                FirstWider if !sizes.is_empty() => sizes[0] = nx + nu + 1,
                LastWider if !sizes.is_empty() => *sizes.last_mut().unwrap() = nx + 1,
                _ => {}
            }
        }
        // The tensors follow the card's sizes, except where a fault makes the sizes far larger than any file.
        let tensor_sizes = sizes.clone();
        let mut card_sizes: Vec<String> = sizes.iter().map(ToString::to_string).collect();
        if has(|f| matches!(f, Huge)) && card_sizes.len() >= 3 {
            card_sizes[1] = (1u64 << 40).to_string();
        }
        if has(|f| matches!(f, Overflow)) && card_sizes.len() >= 3 {
            card_sizes[1] = (usize::MAX / 3).to_string();
        }
        let (states, inputs) = (if has(|f| matches!(f, NoStates)) { 0 } else { nx }, nu);
        let dropout = if case.dropout { 0.2 } else { 0.0 };
        let activation = ["relu", "tanh", "sigmoid", "leaky_relu"][case.activation];
        // Normalizers and bounds, as JSON tokens so that faults can write what no f64 holds.
        let mut norm: Vec<Vec<String>> = [nx + nu, nx + nu, nx, nx]
            .iter()
            .enumerate()
            .map(|(w, &n)| {
                (0..n).map(|_| if w % 2 == 0 { draw.next() - 0.5 } else { 0.5 + draw.next() }).collect::<Vec<_>>()
            })
            .map(|v| numbers(&v))
            .collect();
        let lo_x: Vec<f64> = (0..nx).map(|_| -1.0 - draw.next()).collect();
        let lo_u: Vec<f64> = (0..nu).map(|_| -1.0 - draw.next()).collect();
        let mut bounds: Vec<Vec<String>> = vec![
            numbers(&lo_x),
            numbers(&lo_x.iter().map(|l| l + 0.5 + draw.next()).collect::<Vec<_>>()),
            numbers(&lo_u),
            numbers(&lo_u.iter().map(|l| l + 0.5 + draw.next()).collect::<Vec<_>>()),
        ];
        let norm_keys = [
            "normalizers.inputs.offset",
            "normalizers.inputs.scale",
            "normalizers.targets.offset",
            "normalizers.targets.scale",
        ];
        let bound_keys = ["x_min", "x_max", "u_min", "u_max"];
        let (mut dropout_text, mut activation_text, mut dt_text, mut format) =
            (format!("{dropout:?}"), format!("\"{activation}\""), "0.01".to_string(), "moldy-fnn/1");
        let (mut wraps, mut units) = (if case.optional.0 { nx } else { 0 }, if case.optional.1 { nu } else { 0 });
        for f in &case.faults {
            match f {
                SizesEmpty | SizesOne => blame.push("model card key `sizes`".into()),
                SizesZero(_) | FirstWider | LastWider => blame.push("model card key `sizes[".into()),
                Huge => blame.push("tensor `".into()),
                Overflow => blame.push("model card key `sizes`".into()),
                NoStates => blame.push("model card key `state_names`".into()),
                NormLength(w, long) => {
                    // A length one off the right one, whatever earlier faults did: two faults never cancel.
                    let right = [nx + nu, nx + nu, nx, nx][*w];
                    let wrong = if *long || right == 0 { right + 1 } else { right - 1 };
                    norm[*w].resize(wrong, "1.0".into());
                    blame.push(format!("model card key `{}`", norm_keys[*w]));
                }
                NormValue(w, i, token) => {
                    if norm[*w].is_empty() {
                        norm[*w].push(token.to_string());
                    } else {
                        let i = i.index(norm[*w].len());
                        norm[*w][i] = token.to_string();
                    }
                    blame.push(format!("model card key `{}", norm_keys[*w]));
                }
                BoundsLength(w, long) => {
                    let right = [nx, nx, nu, nu][*w];
                    let wrong = if *long || right == 0 { right + 1 } else { right - 1 };
                    bounds[*w].resize(wrong, "1.0".into());
                    blame.push(format!("model card key `{}", &bound_keys[*w][..2]));
                }
                BoundsOrder(x, i, equal) => {
                    let w = if *x || nu == 0 { 0 } else { 2 };
                    // Fixed values rather than a swap, which a second swap would undo.
                    let n = bounds[w].len().min(bounds[w + 1].len());
                    if n > 0 {
                        let i = i.index(n);
                        bounds[w][i] = "2.0".into();
                        bounds[w + 1][i] = if *equal { "2.0" } else { "1.0" }.into();
                    }
                    blame.push(format!("model card key `{}", &bound_keys[w][..2]));
                }
                BoundsValue(w, i, token) => {
                    if bounds[*w].is_empty() {
                        bounds[*w].push(token.to_string());
                    } else {
                        let i = i.index(bounds[*w].len());
                        bounds[*w][i] = token.to_string();
                    }
                    blame.push(format!("model card key `{}", &bound_keys[*w][..2]));
                }
                Dropout(t) => {
                    dropout_text = t.to_string();
                    blame.push("model card key `dropout`".into());
                }
                Activation(t) => {
                    activation_text = t.to_string();
                    blame.push("model card key `activation`".into());
                }
                Dt(t) => {
                    dt_text = t.to_string();
                    blame.push("model card key `dt`".into());
                }
                Format => {
                    format = "moldy-fnn/0";
                    blame.push("model card key `format`".into());
                }
                Wraps => {
                    wraps = nx + 1;
                    blame.push("model card key `wraps`".into());
                }
                Units => {
                    units = nu + 1;
                    blame.push("model card key `input_units`".into());
                }
                TensorMissing(..) | TensorShape(_) | TensorDtype(_) | TensorNan(..) | TensorOutside(_)
                | TensorExtra => blame.push("tensor `".into()),
                MetadataSizes => blame.push("model card key `__metadata__.sizes`".into()),
            }
        }
        let quoted = |v: Vec<String>| list(&v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>());
        let card = format!(
            concat!(
                r#"{{"format":"{}","sizes":{},"activation":{},"dropout":{},"target":"{}","dt":{},"plant":"fuzz","#,
                r#""state_names":{},"input_names":{},"normalizers":{{"inputs":{{"method":"standard","offset":{},"#,
                r#""scale":{}}},"targets":{{"method":"standard","offset":{},"scale":{}}}}},"x_min":{},"x_max":{},"#,
                r#""u_min":{},"u_max":{},"seed":3,"best_epoch":null,"best_val_loss":0.5,"dataset_key":"k","#,
                r#""spec_hash":"h","moldy_version":"fuzz","wraps":{},"input_units":{}}}"#
            ),
            format,
            list(&card_sizes),
            activation_text,
            dropout_text,
            if case.optional.2 { "next_x" } else { "delta_x" },
            dt_text,
            quoted(names("x", states)),
            quoted(names("u", inputs)),
            list(&norm[0]),
            list(&norm[1]),
            list(&norm[2]),
            list(&norm[3]),
            list(&bounds[0]),
            list(&bounds[1]),
            list(&bounds[2]),
            list(&bounds[3]),
            list(&vec!["false".to_string(); wraps]),
            quoted(vec!["N".to_string(); units]),
        );
        // Tensors: `k.weight` [out, in] and `k.bias` [out] per layer, k the Sequential index.
        let stride = if case.dropout { 3 } else { 2 };
        let mut tensors: Vec<(String, &'static str, Vec<usize>, Vec<f32>)> = Vec::new();
        let mut layers = Vec::new();
        for (l, io) in tensor_sizes.windows(2).enumerate() {
            let (i, o) = (io[0], io[1]);
            let w: Vec<f32> = (0..i * o).map(|_| (draw.next() - 0.5) as f32).collect();
            let b: Vec<f32> = (0..o).map(|_| (draw.next() - 0.5) as f32).collect();
            let mut host = vec![0.0f32; i * o];
            for r in 0..o {
                for c in 0..i {
                    host[c * o + r] = w[r * i + c];
                }
            }
            layers.push((host, b.clone()));
            tensors.push((format!("{}.weight", l * stride), "F32", vec![o, i], w));
            tensors.push((format!("{}.bias", l * stride), "F32", vec![o], b));
        }
        let mut outside = None;
        for f in &case.faults {
            let pick = |k: &prop::sample::Index, n: usize| k.index(n.max(1));
            match f {
                TensorMissing(k, weight) if !tensors.is_empty() => {
                    let at = pick(k, tensors.len() / 2) * 2 + usize::from(!weight);
                    tensors.remove(at.min(tensors.len() - 1));
                }
                TensorExtra => tensors.push(("99.weight".into(), "F32", vec![1], vec![0.5])),
                TensorShape(k) if !tensors.is_empty() => {
                    let at = pick(k, tensors.len());
                    tensors[at].2.push(1);
                }
                TensorDtype(k) if !tensors.is_empty() => {
                    let at = pick(k, tensors.len());
                    tensors[at].1 = "F64";
                }
                TensorNan(k, i) if !tensors.is_empty() => {
                    let at = pick(k, tensors.len());
                    let t = &mut tensors[at];
                    if !t.3.is_empty() {
                        let i = i.index(t.3.len());
                        t.3[i] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][i % 3];
                    }
                }
                TensorOutside(k) if !tensors.is_empty() => outside = Some(pick(k, tensors.len())),
                _ => {}
            }
        }
        let mut header = serde_json::Map::new();
        let mut data = Vec::new();
        for (k, (name, dtype, shape, values)) in tensors.iter().enumerate() {
            let start = data.len();
            data.extend(values.iter().flat_map(|v| v.to_le_bytes()));
            let end = if outside == Some(k) { start + (1 << 20) } else { data.len() };
            header.insert(
                name.clone(),
                serde_json::json!({"dtype": dtype, "shape": shape, "data_offsets": [start, end]}),
            );
        }
        let mut meta = serde_json::Map::new();
        meta.insert("moldy".into(), card.into());
        if case.optional.0 || has(|f| matches!(f, MetadataSizes)) {
            let text = |v: &[String]| v.join(",");
            let shown =
                if has(|f| matches!(f, MetadataSizes)) { "1,2,3,4,5,6,7".to_string() } else { text(&card_sizes) };
            meta.insert("sizes".into(), shown.into());
            meta.insert("format".into(), format.into());
        }
        header.insert("__metadata__".into(), meta.into());
        let head = serde_json::to_vec(&header).unwrap();
        let mut bytes = (head.len() as u64).to_le_bytes().to_vec();
        bytes.extend_from_slice(&head);
        bytes.extend_from_slice(&data);
        Written { bytes, layers, blame: (blame.len() == 1).then(|| blame.remove(0)) }
    }

    #[test]
    fn checkpoint_loader_on_generated_cards_refuses_exactly_the_faulty_ones() {
        let dir = scratch("roundtrip");
        let (valid, faulty) = (AtomicUsize::new(0), AtomicUsize::new(0));
        moldy_fuzzkit::fuzz(
            "checkpoint_cards",
            4000,
            case(),
            |_| budget(64 << 10),
            |case| {
                let written = write(case);
                let count = if case.faults.is_empty() { &valid } else { &faulty };
                count.fetch_add(1, Ordering::Relaxed);
                let outcome = read_checkpoint(Path::new(FILE), &written.bytes);
                if !case.faults.is_empty() {
                    let Err(e) = outcome else { return Err(TestCaseError::fail("a faulty card was accepted")) };
                    prop_assert!(matches!(e, ModelError::Card { .. }), "{e}");
                    let text = e.to_string();
                    prop_assert!(text.starts_with(&format!("load checkpoint {FILE}: ")), "{text}");
                    if let Some(blame) = &written.blame {
                        prop_assert!(text.contains(blame.as_str()), "{text} does not name {blame}");
                    }
                    return Ok(());
                }
                let (card, layers) =
                    outcome.map_err(|e| TestCaseError::fail(format!("a valid card was refused: {e}")))?;
                prop_assert!(layers == written.layers, "the layers read are not the ones written");
                let plant =
                    PlantSignals { plant: "fuzz".into(), states: names("x", case.nx), inputs: names("u", case.nu) };
                prop_assert!(card.check_plant(&plant).is_ok());
                let mut other = plant.clone();
                other.inputs.push("extra".into());
                prop_assert!(card.check_plant(&other).is_err());
                // The crate's own writer round-trips the card and the layers.
                let net = {
                    let (w, b) = card
                        .sizes
                        .windows(2)
                        .zip(&layers)
                        .map(|(io, (w, b))| {
                            let (i, o) = (io[0] as i64, io[1] as i64);
                            (tch::Tensor::from_slice(w).view([1, i, o]), tch::Tensor::from_slice(b).view([1, 1, o]))
                        })
                        .unzip();
                    Network::from_tensors(card.sizes.clone(), card.activation, card.dropout, w, b)
                };
                let path = dir.path().join(format!("{:?}.safetensors", std::thread::current().id()));
                save_checkpoint(&path, &net, 0, &card).map_err(|e| TestCaseError::fail(e.to_string()))?;
                let again = read_checkpoint(&path, &std::fs::read(&path).unwrap())
                    .map_err(|e| TestCaseError::fail(format!("a saved valid card was refused: {e}")))?;
                prop_assert!(again.0 == card && again.1 == layers, "the card or layers changed through save and read");
                if case.seed % 16 == 0 {
                    steps(card, &layers)?;
                }
                Ok(())
            },
        );
        let (valid, faulty) = (valid.into_inner(), faulty.into_inner());
        eprintln!("checkpoint_cards: {valid} valid, {faulty} faulty");
        assert!(valid * 10 > valid + faulty && faulty * 2 > valid + faulty, "{valid} valid, {faulty} faulty");
    }
}
