//! Checkpoints as safetensors with the names and shapes a PyTorch user expects for `torch.nn.Sequential`
//! (`0.weight`, `0.bias`, `2.weight`, …; weights `[out, in]`), and a model card in the metadata saying everything
//! needed to use the model: architecture, normalization, target, dt, signal names and bounds, provenance.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use super::card::{key_at, CardError, ModelCard, PlantSignals};
use super::error::ModelError;
use super::network::Network;

/// Identifies our layout in the metadata; bumped when it changes.
pub const CHECKPOINT_FORMAT: &str = "moldy-fnn/1";

impl ModelCard {
    /// Index of each Linear layer inside the equivalent `torch.nn.Sequential` (Linear, activation[, Dropout]…).
    pub fn linear_indices(&self) -> Vec<usize> {
        let stride = if self.dropout > 0.0 { 3 } else { 2 };
        (0..self.sizes.len().saturating_sub(1)).map(|i| i * stride).collect()
    }

    pub fn architecture(&self) -> String {
        let widths: Vec<String> = self.sizes.iter().map(ToString::to_string).collect();
        format!("{} {:?}", widths.join("-"), self.activation).to_lowercase()
    }

    /// The metadata strings beside the card, for readers that do not parse it (PyTorch users' scripts).
    fn metadata(&self) -> BTreeMap<String, String> {
        let list = |v: &[usize]| v.iter().map(ToString::to_string).collect::<Vec<_>>().join(",");
        let activation = serde_json::to_value(self.activation).ok().and_then(|v| v.as_str().map(str::to_string));
        BTreeMap::from([
            ("format".to_string(), CHECKPOINT_FORMAT.to_string()),
            ("sizes".to_string(), list(&self.sizes)),
            ("activation".to_string(), activation.unwrap_or_default()),
            ("linear_indices".to_string(), list(&self.linear_indices())),
        ])
    }
}

/// One layer on the host: weight `[in, out]` row-major and bias `[out]`.
pub type HostLayer = (Vec<f32>, Vec<f32>);

#[derive(Serialize, Deserialize)]
struct TensorInfo {
    dtype: String,
    shape: Vec<usize>,
    data_offsets: [usize; 2],
}

/// Writes member `member` of `network` with its card to `path` (atomically).
pub fn save(path: &Path, network: &Network, member: usize, card: &ModelCard) -> Result<(), ModelError> {
    let werr = |reason: String| ModelError::Write { file: path.to_path_buf(), reason };
    let mut header = serde_json::Map::new();
    let mut body: Vec<u8> = Vec::new();
    for (i, idx) in card.linear_indices().into_iter().enumerate() {
        // Ours are [in, out] for bmm; torch.nn.Linear stores [out, in].
        let w = network.weights[i].get(member as i64).detach().transpose(0, 1).contiguous().to_device(Device::Cpu);
        let b = network.biases[i].get(member as i64).detach().reshape([-1]).to_device(Device::Cpu);
        for (name, t) in [(format!("{idx}.weight"), w), (format!("{idx}.bias"), b)] {
            let values = Vec::<f32>::try_from(&t.flatten(0, -1)).map_err(|e: tch::TchError| werr(e.to_string()))?;
            let start = body.len();
            body.extend(values.iter().flat_map(|v| v.to_le_bytes()));
            let shape = t.size().iter().map(|&d| d as usize).collect();
            let info = TensorInfo { dtype: "F32".into(), shape, data_offsets: [start, body.len()] };
            header.insert(name, serde_json::to_value(info).expect("tensor info serializes"));
        }
    }
    let mut meta = card.metadata();
    meta.insert("moldy".to_string(), serde_json::to_string(card).expect("card serializes"));
    header.insert("__metadata__".to_string(), serde_json::to_value(meta).expect("metadata serializes"));
    let mut head = serde_json::to_vec(&header).expect("header serializes");
    // The data should start 8-byte aligned.
    while !(8 + head.len()).is_multiple_of(8) {
        head.push(b' ');
    }
    let mut file = (head.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(&head);
    file.extend_from_slice(&body);
    crate::util::hash::write_atomic(path, &file).map_err(|e| werr(e.to_string()))
}

/// Opens the checkpoint at `path` for a model of `plant`: the one check every loader runs before anything uses a
/// checkpoint. The file must be a regular file (not a FIFO or a device that never ends); its card is checked
/// against itself, its tensors and `plant`.
pub fn open(path: &Path, plant: &PlantSignals) -> Result<(ModelCard, Vec<HostLayer>), ModelError> {
    let (card, layers) = load(path)?;
    card.check_plant(plant).map_err(|problem| ModelError::Card { file: path.to_path_buf(), problem })?;
    Ok((card, layers))
}

/// [`read`] of the file at `path`, which must be a regular file.
fn load(path: &Path) -> Result<(ModelCard, Vec<HostLayer>), ModelError> {
    use std::io::Read as _;
    let bad = |reason: String| ModelError::Checkpoint { file: path.to_path_buf(), reason };
    let mut file = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let meta = file.metadata().map_err(|e| bad(e.to_string()))?;
    if !meta.is_file() {
        return Err(bad("not a regular file".into()));
    }
    let mut bytes = Vec::with_capacity(usize::try_from(meta.len()).unwrap_or(0).min(1 << 30));
    file.read_to_end(&mut bytes).map_err(|e| bad(e.to_string()))?;
    read(path, &bytes)
}

/// Reads a checkpoint's `bytes` (`path` names it in errors): its card and its layers as `(weight [in, out], bias
/// [out])` host vectors. The card is checked against itself and every tensor against the architecture the card
/// declares (names, F32, shapes, data inside the file, finite values); memory stays within a few times the input.
pub fn read(path: &Path, bytes: &[u8]) -> Result<(ModelCard, Vec<HostLayer>), ModelError> {
    let bad = |reason: String| ModelError::Checkpoint { file: path.to_path_buf(), reason };
    let wrong = |problem: CardError| ModelError::Card { file: path.to_path_buf(), problem };
    let Some((len, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(bad("truncated: shorter than a safetensors header".into()));
    };
    let n = u64::from_le_bytes(*len);
    let head = usize::try_from(n).ok().and_then(|n| rest.get(..n));
    let head = head.ok_or_else(|| bad(format!("truncated: header of {n} bytes announced, {} follow", rest.len())))?;
    let data = &rest[head.len()..];
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(head).map_err(|e| bad(format!("not a safetensors header: {e}")))?;
    let meta = header.remove("__metadata__").ok_or_else(|| bad("no metadata: not a moldy checkpoint".into()))?;
    let card_text =
        meta.get("moldy").and_then(|v| v.as_str()).ok_or_else(|| bad("no moldy model card in the metadata".into()))?;
    let card = parse_card(card_text).map_err(wrong)?;
    card.check().map_err(wrong)?;
    if card.tensor_bytes().is_none() {
        return Err(wrong(CardError::Value {
            key: "sizes".into(),
            found: format!("{:?}", card.sizes),
            expected: "expected widths whose tensors' size fits in memory".into(),
        }));
    }
    let mut layers = Vec::new();
    for (i, idx) in card.linear_indices().into_iter().enumerate() {
        let (fan_in, fan_out) = (card.sizes[i], card.sizes[i + 1]);
        let w_out_in = tensor(&mut header, data, &card, format!("{idx}.weight"), &[fan_out, fan_in]).map_err(wrong)?;
        let b = tensor(&mut header, data, &card, format!("{idx}.bias"), &[fan_out]).map_err(wrong)?;
        // Back to our [in, out] layout.
        let mut w = vec![0.0f32; fan_in * fan_out];
        for o in 0..fan_out {
            for i2 in 0..fan_in {
                w[i2 * fan_out + o] = w_out_in[o * fan_in + i2];
            }
        }
        layers.push((w, b));
    }
    if let Some(extra) = header.keys().next() {
        return Err(wrong(CardError::Tensor {
            tensor: extra.clone(),
            found: "present".into(),
            expected: format!("expected only the tensors of the card's architecture {}", card.architecture()),
        }));
    }
    check_metadata(&card, &meta).map_err(wrong)?;
    Ok((card, layers))
}

/// The card from its JSON `text`, the key where reading stopped named on failure.
fn parse_card(text: &str) -> Result<ModelCard, CardError> {
    let unreadable = |e: serde_json::Error| {
        let reason = e.to_string();
        // serde's position is inside the card's own text, which the key already locates.
        let reason = reason.rsplit_once(" at line ").map_or(reason.as_str(), |(r, _)| r).to_string();
        // A missing key is reported at its object's closing brace: past it, the path is the object's.
        let column = if reason.starts_with("missing field") { e.column() + 1 } else { e.column() };
        CardError::Unreadable { key: key_at(text, e.line(), column), reason }
    };
    let value: serde_json::Value = serde_json::from_str(text).map_err(unreadable)?;
    // Another format's card may have other keys: its format is the first thing to say.
    match value.get("format").and_then(|f| f.as_str()) {
        Some(CHECKPOINT_FORMAT) => {}
        other => {
            return Err(CardError::Value {
                key: "format".into(),
                found: other.map_or_else(|| "missing".to_string(), |f| format!("{f:?}")),
                expected: format!("expected this moldy's {CHECKPOINT_FORMAT:?}"),
            })
        }
    }
    serde_json::from_str(text).map_err(unreadable)
}

/// The metadata strings beside the card, where present, say what the card says (a PyTorch script reads them).
fn check_metadata(card: &ModelCard, meta: &serde_json::Value) -> Result<(), CardError> {
    for (key, expected) in card.metadata() {
        match meta.get(&key) {
            None => {}
            Some(serde_json::Value::String(found)) if *found == expected => {}
            Some(found) => {
                return Err(CardError::Value {
                    key: format!("__metadata__.{key}"),
                    found: found.to_string(),
                    expected: format!("expected {expected:?}, as the card says"),
                })
            }
        }
    }
    Ok(())
}

/// Takes tensor `name` of `shape` out of `header` and reads its values from `data`.
fn tensor(
    header: &mut serde_json::Map<String, serde_json::Value>,
    data: &[u8],
    card: &ModelCard,
    name: String,
    shape: &[usize],
) -> Result<Vec<f32>, CardError> {
    let needs = || format!("the card's architecture {} needs F32 {shape:?}", card.architecture());
    let problem = |found: String, expected: String| CardError::Tensor { tensor: name.clone(), found, expected };
    let v = header.remove(&name).ok_or_else(|| problem("missing".into(), needs()))?;
    let info: TensorInfo = serde_json::from_value(v)
        .map_err(|e| problem(format!("unreadable ({e})"), "expected dtype, shape and data_offsets".into()))?;
    if info.dtype != "F32" || info.shape != shape {
        return Err(problem(format!("{} {:?}", info.dtype, info.shape), needs()));
    }
    // The card's tensor bytes fit in usize (checked by the caller), so neither product overflows.
    let bytes = shape.iter().product::<usize>() * 4;
    let [a, b] = info.data_offsets;
    let raw = data.get(a..b).filter(|r| r.len() == bytes).ok_or_else(|| {
        problem(
            format!("at bytes {a}..{b} of a {}-byte data section", data.len()),
            format!("expected {bytes} bytes within the file (truncated?)"),
        )
    })?;
    let values: Vec<f32> = raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        let at: Vec<usize> = if shape.len() == 2 { vec![k / shape[1], k % shape[1]] } else { vec![k] };
        return Err(problem(format!("{} at {at:?}", values[k]), "expected finite values".into()));
    }
    Ok(values)
}

/// Stacks checkpoints of one architecture into one network (member k = checkpoint k).
pub fn stack(
    path_of: &dyn Fn(usize) -> String,
    loaded: &[(ModelCard, Vec<HostLayer>)],
    device: Device,
) -> Result<Network, ModelError> {
    let Some((first, _)) = loaded.first() else {
        return Err(ModelError::Config { field: "models", reason: "no model given".into() });
    };
    for (k, (card, _)) in loaded.iter().enumerate() {
        if card.sizes != first.sizes || card.activation != first.activation {
            return Err(ModelError::Checkpoint {
                file: path_of(k).into(),
                reason: format!(
                    "architecture {} differs from {} of the others",
                    card.architecture(),
                    first.architecture()
                ),
            });
        }
    }
    let e = loaded.len() as i64;
    let mut weights = Vec::new();
    let mut biases = Vec::new();
    for (i, w) in first.sizes.windows(2).enumerate() {
        let (fi, fo) = (w[0] as i64, w[1] as i64);
        let ws: Vec<f32> = loaded.iter().flat_map(|(_, l)| l[i].0.iter().copied()).collect();
        let bs: Vec<f32> = loaded.iter().flat_map(|(_, l)| l[i].1.iter().copied()).collect();
        weights.push(Tensor::from_slice(&ws).view([e, fi, fo]).to_device(device));
        biases.push(Tensor::from_slice(&bs).view([e, 1, fo]).to_device(device));
    }
    Ok(Network::from_tensors(first.sizes.clone(), first.activation, first.dropout, weights, biases))
}

#[cfg(test)]
impl ModelCard {
    /// A card for tests: layer widths `sizes`, states `x0…` and inputs `u0…`, no normalization, ReLU, bounds ±10 on
    /// the states and ±1 on the inputs; tests override what they need with struct update syntax.
    pub(crate) fn for_test(sizes: &[usize]) -> Self {
        use crate::data::Normalizers;
        use crate::spec::{Activation, Target};
        let (n_in, n_out) = (sizes[0], *sizes.last().expect("at least one layer"));
        let unit = |n: usize| crate::data::Normalizer {
            method: crate::spec::Normalization::None,
            offset: vec![0.0; n],
            scale: vec![1.0; n],
        };
        ModelCard {
            format: CHECKPOINT_FORMAT.into(),
            sizes: sizes.to_vec(),
            activation: Activation::Relu,
            dropout: 0.0,
            target: Target::DeltaX,
            dt: 0.01,
            plant: "test".into(),
            state_names: (0..n_out).map(|i| format!("x{i}")).collect(),
            input_names: (0..n_in - n_out).map(|i| format!("u{i}")).collect(),
            normalizers: Normalizers { inputs: unit(n_in), targets: unit(n_out) },
            x_min: vec![-10.0; n_out],
            x_max: vec![10.0; n_out],
            u_min: vec![-1.0; n_in - n_out],
            u_max: vec![1.0; n_in - n_out],
            seed: 0,
            best_epoch: None,
            best_val_loss: 0.0,
            dataset_key: String::new(),
            spec_hash: String::new(),
            moldy_version: String::new(),
            state_units: vec![],
            input_units: vec![],
            wraps: vec![],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Normalizer, Normalizers};
    use crate::model::LearnedModel;
    use crate::spec::{Activation, Init, Normalization};
    use crate::test_dir::TempDir;
    use std::path::PathBuf;

    fn card(sizes: &[usize], dropout: f64) -> ModelCard {
        let norm = |cols: usize, k: f64| Normalizer {
            method: Normalization::Standard,
            offset: (0..cols).map(|i| 0.1 * i as f64 * k).collect(),
            scale: (0..cols).map(|i| 1.0 + 0.5 * i as f64 * k).collect(),
        };
        let (n_in, n_out) = (sizes[0], *sizes.last().unwrap());
        ModelCard {
            activation: Activation::Tanh,
            dropout,
            normalizers: Normalizers { inputs: norm(n_in, 1.0), targets: norm(n_out, 2.0) },
            seed: 3,
            best_epoch: Some(4),
            best_val_loss: 0.5,
            dataset_key: "k".into(),
            spec_hash: "h".into(),
            moldy_version: "test".into(),
            ..ModelCard::for_test(sizes)
        }
    }

    /// The plant signals of `ModelCard::for_test(sizes)`.
    fn signals(sizes: &[usize]) -> PlantSignals {
        let c = ModelCard::for_test(sizes);
        PlantSignals { plant: c.plant, states: c.state_names, inputs: c.input_names }
    }

    /// A saved checkpoint of `sizes` with its card's JSON text edited by `edit` (which must change it).
    fn edited(dir: &TempDir, sizes: &[usize], edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
        let net = Network::new(sizes, Activation::Tanh, 0.0, Init::XavierUniform, &[1], Device::Cpu);
        let path = dir.0.join("edited.safetensors");
        save(&path, &net, 0, &card(sizes, 0.0)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let mut card: serde_json::Value =
            serde_json::from_str(header["__metadata__"]["moldy"].as_str().unwrap()).unwrap();
        let before = card.clone();
        edit(&mut card);
        assert_ne!(card, before, "the edit changes the card");
        header["__metadata__"]["moldy"] = card.to_string().into();
        let head = serde_json::to_vec(&header).unwrap();
        let mut out = (head.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&head);
        out.extend_from_slice(&bytes[8 + n..]);
        std::fs::write(&path, out).unwrap();
        path
    }

    #[test]
    fn inconsistent_cards_are_refused_naming_the_key_before_any_tensor_is_read() {
        let dir = TempDir::new("ckpt-card");
        let sizes = [5, 8, 3];
        let refused = |edit: &dyn Fn(&mut serde_json::Value)| {
            let path = edited(&dir, &sizes, edit);
            let err = load(&path).map(|_| ()).unwrap_err();
            assert!(matches!(err, ModelError::Card { .. }), "{err}");
            let text = err.to_string();
            assert!(text.starts_with(&format!("load checkpoint {}: ", path.display())), "{text}");
            text
        };
        let err = refused(&|c| c["sizes"] = serde_json::json!([]));
        assert!(err.ends_with("model card key `sizes` has 0 entries, at least 2 expected (the inputs' width, any hidden widths, the outputs' width)"), "{err}");
        let err = refused(&|c| c["normalizers"]["inputs"]["scale"].as_array_mut().unwrap().truncate(4));
        assert!(err.ends_with("model card key `normalizers.inputs.scale` has 4 entries, 5 expected (the card's 3 states and 2 inputs)"), "{err}");
        let err = refused(&|c| c["u_min"] = serde_json::json!([]));
        assert!(err.ends_with("model card key `u_min` has 0 entries, 2 expected (the card's 2 inputs)"), "{err}");
        let err = refused(&|c| c["activation"] = "relux".into());
        assert!(err.contains("model card key `activation`: unknown variant `relux`"), "{err}");
        let err = refused(&|c| c["sizes"][1] = "8".into());
        assert!(err.contains("model card key `sizes[1]`: invalid type: string \"8\""), "{err}");
        let err = refused(&|c| drop(c.as_object_mut().unwrap().remove("dt")));
        assert!(err.ends_with("model card: missing field `dt`"), "{err}");
        let err = refused(&|c| c["format"] = "moldy-fnn/9".into());
        assert!(
            err.ends_with("model card key `format` is \"moldy-fnn/9\", expected this moldy's \"moldy-fnn/1\""),
            "{err}"
        );
        // A first layer one column wider than the names: the card's sizes and tensors agree, its names do not.
        let net = Network::new(&[6, 8, 3], Activation::Tanh, 0.0, Init::XavierUniform, &[1], Device::Cpu);
        let wide = dir.0.join("wide.safetensors");
        save(&wide, &net, 0, &ModelCard { sizes: vec![6, 8, 3], ..card(&sizes, 0.0) }).unwrap();
        let err = load(&wide).map(|_| ()).unwrap_err().to_string();
        assert!(
            err.ends_with("model card key `sizes[0]` is 6, expected 5 (the card's 3 states and 2 inputs)"),
            "{err}"
        );
    }

    #[test]
    fn tensors_metadata_and_plant_are_checked_against_the_card() {
        let dir = TempDir::new("ckpt-tensors");
        let sizes = [5, 8, 3];
        let net = Network::new(&sizes, Activation::Tanh, 0.0, Init::XavierUniform, &[1], Device::Cpu);
        let path = dir.0.join("t.safetensors");
        save(&path, &net, 0, &card(&sizes, 0.0)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // A NaN in the output bias (the last 4 bytes of the data: `2.bias`[2]).
        let mut nan = bytes.clone();
        let end = nan.len();
        nan[end - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = read(&path, &nan).map(|_| ()).unwrap_err().to_string();
        assert!(err.ends_with("tensor `2.bias` is NaN at [2], expected finite values"), "{err}");
        // The metadata strings a PyTorch script reads must say what the card says.
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let lied = text.replacen("\"sizes\":\"5,8,3\"", "\"sizes\":\"5,9,3\"", 1);
        assert_ne!(lied, text);
        let err = read(&path, lied.as_bytes()).map(|_| ()).unwrap_err().to_string();
        assert!(
            err.ends_with("model card key `__metadata__.sizes` is \"5,9,3\", expected \"5,8,3\", as the card says"),
            "{err}"
        );
        // The plant the model is used with.
        let other = PlantSignals {
            plant: "grub".into(),
            states: vec!["p0".into(), "x1".into(), "x2".into()],
            ..signals(&sizes)
        };
        let err = open(&path, &other).map(|_| ()).unwrap_err().to_string();
        assert!(
            err.contains(
                "model card key `state_names` names 3 signals [\"x0\", \"x1\", \"x2\"], the plant `grub` has 3"
            ),
            "{err}"
        );
        assert!(open(&path, &signals(&sizes)).is_ok());
        // Not a regular file: a directory (a FIFO would block a reader that does not look).
        let err = load(&dir.0).map(|_| ()).unwrap_err().to_string();
        assert!(err.ends_with("not a regular file"), "{err}");
    }

    #[test]
    fn save_load_round_trip_preserves_the_model() {
        let dir = TempDir::new("ckpt");
        let sizes = [5, 16, 16, 3];
        let net = Network::new(&sizes, Activation::Tanh, 0.0, Init::XavierUniform, &[1, 2], Device::Cpu);
        let path = dir.0.join("rt.safetensors");
        save(&path, &net, 1, &card(&sizes, 0.0)).unwrap();
        let model = LearnedModel::load(std::slice::from_ref(&path), Device::Cpu, &signals(&sizes)).unwrap();
        assert_eq!(model.cards[0], card(&sizes, 0.0));
        let x = crate::model::network::normal_tensor(&[1, 4, 5], 1);
        let a = net.select(&[1]).forward(&x, None);
        let b = model.network.forward(&x, None);
        assert!((a - b).abs().max().double_value(&[]) < 1e-7);
    }

    #[test]
    fn corrupt_or_mismatched_checkpoints_are_refused_with_reasons() {
        let dir = TempDir::new("ckpt");
        let sizes = [5, 8, 3];
        let net = Network::new(&sizes, Activation::Tanh, 0.0, Init::XavierUniform, &[1], Device::Cpu);
        let path = dir.0.join("bad.safetensors");
        save(&path, &net, 0, &card(&sizes, 0.0)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
        let err = load(&path).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
        // A card claiming another architecture than the tensors hold.
        let lying = dir.0.join("lying.safetensors");
        save(&lying, &net, 0, &card(&sizes, 0.0)).unwrap();
        let mut bytes = std::fs::read(&lying).unwrap();
        let needle = b"\\\"sizes\\\":[5,8,3]";
        let at = bytes.windows(needle.len()).position(|w| w == needle).expect("the card names its sizes");
        bytes[at + needle.len() - 4] = b'9';
        std::fs::write(&lying, &bytes).unwrap();
        let err = load(&lying).map(|_| ()).unwrap_err().to_string();
        assert!(
            err.contains("tensor `0.weight` is F32 [8, 5], the card's architecture 5-9-3 tanh needs F32 [9, 5]"),
            "{err}"
        );
        // Two checkpoints of different architectures cannot run as one model.
        let other = dir.0.join("other.safetensors");
        let net2 = Network::new(&[5, 4, 3], Activation::Tanh, 0.0, Init::XavierUniform, &[1], Device::Cpu);
        save(&other, &net2, 0, &card(&[5, 4, 3], 0.0)).unwrap();
        let ok = dir.0.join("ok.safetensors");
        save(&ok, &net, 0, &card(&sizes, 0.0)).unwrap();
        let err = LearnedModel::load(&[ok, other], Device::Cpu, &signals(&sizes)).map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("architecture 5-4-3 tanh differs from 5-8-3 tanh"), "{err}");
        assert!(load(&dir.0.join("absent.safetensors")).is_err());
    }

    /// The README's PyTorch snippet, run with the project's Python, steps a moldy checkpoint like moldy does.
    #[test]
    fn readme_pytorch_snippet_matches_moldy() {
        let python = concat!(env!("CARGO_MANIFEST_DIR"), "/.venv/bin/python");
        let has_torch = std::process::Command::new(python).args(["-c", "import torch"]).output();
        if !has_torch.is_ok_and(|o| o.status.success()) {
            // make setup installs torch there unless you gave your own LIBTORCH.
            let reason = format!("{python} has no torch (make setup installs it unless LIBTORCH is set)");
            assert!(std::env::var_os("CI").is_none() || std::env::var_os("LIBTORCH").is_some(), "{reason}");
            moldy_kernels::isa::testing::skipped(
                "model::checkpoint::tests::readme_pytorch_snippet_matches_moldy",
                &reason,
            );
            return;
        }
        let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
        let block = readme.split("<!-- load-model -->\n```python\n").nth(1).unwrap().split("```").next().unwrap();
        assert!(block.lines().count() <= 20, "the snippet should stay short");
        let dir = TempDir::new("ckpt-py");
        for dropout in [0.0, 0.2] {
            let sizes = [6, 32, 32, 4];
            let net = Network::new(&sizes, Activation::Tanh, dropout, Init::XavierUniform, &[7], Device::Cpu);
            let path = dir.0.join(format!("py-{dropout}.safetensors"));
            save(&path, &net, 0, &card(&sizes, dropout)).unwrap();
            let model = LearnedModel::load(std::slice::from_ref(&path), Device::Cpu, &signals(&sizes)).unwrap();
            let x = crate::model::network::normal_tensor(&[1, 5, 4], 2) * 3.0;
            let u = crate::model::network::normal_tensor(&[1, 5, 2], 3) * 2.0; // beyond ±1: clamped
            let ours: Vec<f32> = Vec::try_from(&model.step(&x, &u).flatten(0, -1)).unwrap();
            let xs: Vec<f32> = Vec::try_from(&x.flatten(0, -1)).unwrap();
            let us: Vec<f32> = Vec::try_from(&u.flatten(0, -1)).unwrap();
            let script = format!(
                "{block}\nstep, card = load_moldy({path:?})\nx = torch.tensor({xs:?}).reshape(5, 4)\nu = torch.tensor({us:?}).reshape(5, 2)\nprint(json.dumps(step(x, u).flatten().tolist()))\n"
            );
            let out = std::process::Command::new(python).arg("-c").arg(&script).output().unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let theirs: Vec<f32> = serde_json::from_slice(&out.stdout).unwrap();
            assert_eq!(theirs.len(), ours.len());
            let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "PyTorch and moldy differ by {worst} (dropout {dropout})");
        }
    }
}
