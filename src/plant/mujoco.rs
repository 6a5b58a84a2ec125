//! MuJoCo plants: any MJCF model as a simulated robot. The observed states are chosen by name (joint positions
//! and velocities, fixed tendons' lengths and velocities, actuator activations, sensor values), the inputs are
//! actuators by name; MuJoCo's own timestep, integrator and solver come from the model, and each copy keeps its
//! whole `mjData`, so what moldy does not observe (the individual disks of a continuum joint, the solver's warm
//! start) carries over from step to step.
//!
//! A state is recorded after a step from the state the step reached: when the selection reads sensors or needs
//! MuJoCo's derived quantities, `mj_forward` runs after the step (MuJoCo itself fills `sensordata` at the start
//! of the next step, from the state before it).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use mujoco_rs::wrappers::mj_data::MjtWarning;
use mujoco_rs::wrappers::mj_model::{MjtJoint, MjtWrap};
use rayon::prelude::*;

use super::dynamics::{intern, Bounds, Instances, Plant, Signal};

/// One copy of a model's state: `mjData`, sharing the model.
type Data = MjData<Arc<MjModel>>;

/// The MuJoCo version mujoco-rs's bindings were generated for: the only library they may be linked against.
pub const MUJOCO_VERSION: &str = "3.17.0";

/// Copies stepped on one thread below this count: MuJoCo steps of small models take microseconds, less than
/// handing rows to other threads.
const PARALLEL_ROWS: usize = 8;

/// What a MuJoCo model cannot give.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MujocoError {
    #[error("the MuJoCo library loaded is version {found}, moldy's bindings are for {MUJOCO_VERSION} (`make setup` installs it; check LD_LIBRARY_PATH)")]
    Version { found: String },
    #[error("{path}: MuJoCo rejects the model: {message}")]
    Load { path: PathBuf, message: String },
    #[error("the model has no actuators, so nothing can drive it")]
    NoActuators,
    /// A state or input that the model cannot give, with its place in the selection.
    #[error("{which}: {message}")]
    Selection { which: Which, message: String },
}

/// Why a MuJoCo library of version `found` cannot serve moldy's bindings, if it cannot (they are made for exactly
/// one version, and mujoco-rs stops the process on another).
pub fn mujoco_version_problem(found: &str) -> Option<MujocoError> {
    (found != MUJOCO_VERSION).then(|| MujocoError::Version { found: found.to_string() })
}

/// A place in the selection of states and inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    State(usize),
    Input(usize),
}

impl std::fmt::Display for Which {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Which::State(i) => write!(f, "state {i}"),
            Which::Input(i) => write!(f, "input {i}"),
        }
    }
}

/// The model element a state reads.
#[derive(Debug, Clone, PartialEq)]
pub enum Element {
    /// A hinge or slide joint's position.
    Joint(String),
    /// A hinge or slide joint's velocity.
    JointVelocity(String),
    /// A fixed tendon's length: the weighted sum of its joints' positions.
    Tendon(String),
    /// A fixed tendon's velocity.
    TendonVelocity(String),
    /// An actuator's activation (a chamber's pressure under `dyntype="filter"`).
    Activation(String),
    /// One component of a sensor's values; read only: the state the sensor sees is set through the others.
    Sensor(String, usize),
}

/// One observed state: what it reads, and its name, unit and bounds in moldy.
#[derive(Debug, Clone, PartialEq)]
pub struct StateChoice {
    pub element: Element,
    pub name: String,
    pub unit: String,
    pub min: f64,
    pub max: f64,
}

/// One input: the actuator it commands, its name and unit in moldy, and bounds that narrow its `ctrlrange`.
#[derive(Debug, Clone, PartialEq)]
pub struct InputChoice {
    pub actuator: String,
    pub name: String,
    pub unit: String,
    pub min: Option<f64>,
    pub max: Option<f64>,
}

/// How a state is read from, and written into, one `mjData`.
#[derive(Debug, Clone)]
enum Read {
    Qpos(usize),
    Qvel(usize),
    /// A fixed tendon, as (address, coefficient) of each joint on it: the length is Σ c·q, and a length
    /// L is put into the joints as the least-norm q = c·L / Σ c², which bends every joint of a stack alike.
    TendonLength(Vec<(usize, f64)>),
    TendonVelocity(Vec<(usize, f64)>),
    Act(usize),
    Sensor(usize),
}

/// A loaded MJCF model.
#[derive(Debug, Clone)]
pub struct MujocoModel {
    model: Arc<MjModel>,
    path: PathBuf,
}

impl MujocoModel {
    /// Loads `path`, after making sure the linked library is the one the bindings were made for.
    pub fn load(path: &Path) -> Result<Self, MujocoError> {
        if let Some(wrong) = mujoco_version_problem(mujoco_rs::mujoco_version()) {
            return Err(wrong);
        }
        let load = |message: String| MujocoError::Load { path: path.to_path_buf(), message };
        if path.to_str().is_none_or(|p| p.contains('\0')) {
            return Err(load("the path is not UTF-8 text without NUL bytes".into()));
        }
        let model = MjModel::from_xml(path).map_err(|e| load(e.to_string()))?;
        if model.ffi().nu == 0 {
            return Err(MujocoError::NoActuators);
        }
        Ok(Self { model: Arc::new(model), path: path.to_path_buf() })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// MuJoCo's timestep, s.
    pub fn timestep(&self) -> f64 {
        self.model.opt().timestep
    }

    /// The model file's name without its extension: the robot's name when the spec gives none.
    pub fn name(&self) -> String {
        self.path.file_stem().map_or_else(|| "mujoco".into(), |s| s.to_string_lossy().into_owned())
    }

    /// The id of the model's `what` (joint, tendon, actuator, sensor) named `name`, or the message that it has none
    /// of that name, listing those it has.
    fn find(&self, kind: MjtObjBase, what: &str, name: &str) -> Result<usize, String> {
        let found = (!name.contains('\0')).then(|| self.model.name_to_id(kind, name)).flatten();
        found.ok_or_else(|| {
            let f = self.model.ffi();
            let count = match kind {
                MjtObjBase::mjOBJ_JOINT => f.njnt,
                MjtObjBase::mjOBJ_TENDON => f.ntendon,
                MjtObjBase::mjOBJ_ACTUATOR => f.nu,
                _ => f.nsensor,
            } as usize;
            let known: Vec<&str> = (0..count).filter_map(|i| self.model.id_to_name(kind, i)).collect();
            if known.is_empty() {
                format!("the model has no {what} named `{name}` (it has no named {what}s)")
            } else {
                format!("the model has no {what} named `{name}` ({what}s: {})", known.join(", "))
            }
        })
    }
}

/// A MuJoCo model with its selection: a `Plant`. Cloning shares the model.
#[derive(Debug, Clone)]
pub struct MujocoPlant {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    model: Arc<MjModel>,
    name: &'static str,
    states: &'static [Signal],
    inputs: &'static [Signal],
    bounds: Bounds,
    reads: Vec<Read>,
    /// The actuator of each input.
    actuators: Vec<usize>,
    /// Whether reading the states needs `mj_forward` after a step: sensors do; positions, velocities, fixed
    /// tendons and activations are read from the state itself.
    forward: bool,
    /// The observed initial state (the model's first keyframe, or its reference pose at rest).
    initial: Vec<f64>,
    timestep: f64,
}

impl MujocoPlant {
    /// `model` observed through `states` and driven through `inputs`, named `name`.
    pub fn new(
        model: &MujocoModel,
        name: &str,
        states: &[StateChoice],
        inputs: &[InputChoice],
    ) -> Result<Self, MujocoError> {
        let m = &model.model;
        let mut reads = Vec::with_capacity(states.len());
        let mut forward = false;
        for (i, s) in states.iter().enumerate() {
            let fail = |message: String| MujocoError::Selection { which: Which::State(i), message };
            let read = match &s.element {
                Element::Joint(j) | Element::JointVelocity(j) => {
                    let id = model.find(MjtObjBase::mjOBJ_JOINT, "joint", j).map_err(fail)?;
                    if !matches!(m.jnt_type()[id], MjtJoint::mjJNT_HINGE | MjtJoint::mjJNT_SLIDE) {
                        return Err(fail(format!(
                            "joint `{j}` is a ball or free joint; a state reads one hinge or slide joint"
                        )));
                    }
                    match s.element {
                        Element::Joint(_) => Read::Qpos(m.jnt_qposadr()[id] as usize),
                        _ => Read::Qvel(m.jnt_dofadr()[id] as usize),
                    }
                }
                Element::Tendon(t) | Element::TendonVelocity(t) => {
                    let id = model.find(MjtObjBase::mjOBJ_TENDON, "tendon", t).map_err(fail)?;
                    let (adr, num) = (m.tendon_adr()[id] as usize, m.tendon_num()[id] as usize);
                    let mut joints = Vec::with_capacity(num);
                    for w in adr..adr + num {
                        if m.wrap_type()[w] != MjtWrap::mjWRAP_JOINT {
                            return Err(fail(format!(
                                "tendon `{t}` is spatial; a state reads a fixed tendon (a weighted sum of joints)"
                            )));
                        }
                        let joint = m.wrap_objid()[w] as usize;
                        let adr = match s.element {
                            Element::Tendon(_) => m.jnt_qposadr()[joint],
                            _ => m.jnt_dofadr()[joint],
                        };
                        joints.push((adr as usize, m.wrap_prm()[w]));
                    }
                    if joints.iter().all(|(_, c)| *c == 0.0) {
                        return Err(fail(format!("tendon `{t}` has no joint with a non-zero coefficient")));
                    }
                    match s.element {
                        Element::Tendon(_) => Read::TendonLength(joints),
                        _ => Read::TendonVelocity(joints),
                    }
                }
                Element::Activation(a) => {
                    let id = model.find(MjtObjBase::mjOBJ_ACTUATOR, "actuator", a).map_err(fail)?;
                    let (adr, num) = (m.actuator_actadr()[id], m.actuator_actnum()[id]);
                    if adr < 0 || num < 1 {
                        return Err(fail(format!(
                            "actuator `{a}` has no activation (give it a `dyntype`, such as `filter` with a time \
                             constant, or read what it moves instead)"
                        )));
                    }
                    // The last of an actuator's activations is the one its force follows.
                    Read::Act((adr + num - 1) as usize)
                }
                Element::Sensor(name, component) => {
                    let id = model.find(MjtObjBase::mjOBJ_SENSOR, "sensor", name).map_err(fail)?;
                    let dim = m.sensor_dim()[id] as usize;
                    if *component >= dim {
                        return Err(fail(format!(
                            "sensor `{name}` gives {dim} value{}; component {component} is not one of them",
                            if dim == 1 { "" } else { "s" }
                        )));
                    }
                    forward = true;
                    Read::Sensor(m.sensor_adr()[id] as usize + component)
                }
            };
            reads.push(read);
        }
        let mut actuators = Vec::with_capacity(inputs.len());
        let (mut u_min, mut u_max) = (Vec::new(), Vec::new());
        for (i, c) in inputs.iter().enumerate() {
            let fail = |message: String| MujocoError::Selection { which: Which::Input(i), message };
            let id = model.find(MjtObjBase::mjOBJ_ACTUATOR, "actuator", &c.actuator).map_err(fail)?;
            let limited = m.actuator_ctrllimited()[id];
            let [lo, hi] = m.actuator_ctrlrange()[id];
            let (lo, hi) = if limited { (lo, hi) } else { (f64::NEG_INFINITY, f64::INFINITY) };
            let (min, max) = (c.min.unwrap_or(lo), c.max.unwrap_or(hi));
            if !(min.is_finite() && max.is_finite()) {
                return Err(fail(format!(
                    "actuator `{}` has no `ctrlrange`; give the input's `min` and `max`",
                    c.actuator
                )));
            }
            if min < lo || max > hi {
                return Err(fail(format!(
                    "[{min}, {max}] reaches outside actuator `{}`'s ctrlrange [{lo}, {hi}], which MuJoCo clamps to",
                    c.actuator
                )));
            }
            if min >= max {
                return Err(fail(format!("the bounds must have min < max, got [{min}, {max}]")));
            }
            actuators.push(id);
            u_min.push(min);
            u_max.push(max);
        }
        let signals = |list: Vec<(&str, &str)>| -> &'static [Signal] {
            let v: Vec<Signal> = list.into_iter().map(|(n, u)| Signal { name: intern(n), unit: intern(u) }).collect();
            intern_signals(v)
        };
        let bounds = Bounds {
            x_min: states.iter().map(|s| s.min).collect(),
            x_max: states.iter().map(|s| s.max).collect(),
            u_min,
            u_max,
        };
        let mut inner = Inner {
            model: model.model.clone(),
            name: intern(name),
            states: signals(states.iter().map(|s| (s.name.as_str(), s.unit.as_str())).collect()),
            inputs: signals(inputs.iter().map(|s| (s.name.as_str(), s.unit.as_str())).collect()),
            bounds,
            reads,
            actuators,
            forward,
            initial: Vec::new(),
            timestep: model.timestep(),
        };
        let mut data = MjData::new(inner.model.clone());
        inner.start(&mut data);
        data.forward();
        let mut initial = vec![0.0; states.len()];
        inner.observe(&data, &mut initial);
        inner.initial = initial;
        Ok(Self { inner: Arc::new(inner) })
    }
}

/// `signals` as a `&'static` slice, stored once per distinct list (see `intern`).
fn intern_signals(signals: Vec<Signal>) -> &'static [Signal] {
    use std::sync::Mutex;
    static LISTS: Mutex<Vec<&'static [Signal]>> = Mutex::new(Vec::new());
    let mut lists = LISTS.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(known) = lists.iter().find(|l| **l == signals.as_slice()) {
        return known;
    }
    let leaked: &'static [Signal] = Box::leak(signals.into_boxed_slice());
    lists.push(leaked);
    leaked
}

impl Inner {
    /// Puts `data` at the model's initial state: its first keyframe if it has one, else its reference pose at rest.
    fn start(&self, data: &mut Data) {
        if self.model.ffi().nkey > 0 {
            data.reset_keyframe(0).expect("keyframe 0 exists");
        } else {
            data.reset();
        }
    }

    /// Writes the observed state `x` into `data`, started from the initial state: every state but a sensor's
    /// (which MuJoCo computes from the others) sets what it reads.
    fn put(&self, data: &mut Data, x: &[f64]) {
        self.start(data);
        for (read, &v) in self.reads.iter().zip(x) {
            match read {
                Read::Qpos(a) => data.qpos_mut()[*a] = v,
                Read::Qvel(a) => data.qvel_mut()[*a] = v,
                Read::TendonLength(joints) => spread(data.qpos_mut(), joints, v),
                Read::TendonVelocity(joints) => spread(data.qvel_mut(), joints, v),
                Read::Act(a) => data.act_mut()[*a] = v,
                Read::Sensor(_) => {}
            }
        }
        data.forward();
    }

    /// The observed state of `data` into `x`.
    fn observe(&self, data: &Data, x: &mut [f64]) {
        for (read, out) in self.reads.iter().zip(x.iter_mut()) {
            *out = match read {
                Read::Qpos(a) => data.qpos()[*a],
                Read::Qvel(a) => data.qvel()[*a],
                Read::TendonLength(joints) => joints.iter().map(|&(a, c)| c * data.qpos()[a]).sum(),
                Read::TendonVelocity(joints) => joints.iter().map(|&(a, c)| c * data.qvel()[a]).sum(),
                Read::Act(a) => data.act()[*a],
                Read::Sensor(a) => data.sensordata()[*a],
            };
        }
    }

    /// `steps` MuJoCo steps of one copy under the command `u`, its new observed state into `x`; a copy whose
    /// accelerations MuJoCo found unusable (it then resets the copy itself) reads as not a number, so that the
    /// trial or sample it belongs to fails rather than jump back to the start.
    fn advance(&self, data: &mut Data, u: &[f64], steps: usize, x: &mut [f64]) {
        for (&a, &v) in self.actuators.iter().zip(u) {
            data.ctrl_mut()[a] = v;
        }
        let bad = |d: &Data| d.warning()[MjtWarning::mjWARN_BADQACC as usize].number;
        let before = bad(data);
        for _ in 0..steps {
            data.step();
        }
        if self.forward {
            data.forward();
        }
        if bad(data) != before {
            x.fill(f64::NAN);
        } else {
            self.observe(data, x);
        }
    }
}

/// Puts `value` into the joints of a fixed tendon as the least-norm solution of Σ c·q = value.
fn spread(q: &mut [f64], joints: &[(usize, f64)], value: f64) {
    let norm: f64 = joints.iter().map(|(_, c)| c * c).sum();
    for &(a, c) in joints {
        q[a] = c * value / norm;
    }
}

impl Plant for MujocoPlant {
    fn name(&self) -> &'static str {
        self.inner.name
    }
    fn states(&self) -> &'static [Signal] {
        self.inner.states
    }
    fn inputs(&self) -> &'static [Signal] {
        self.inner.inputs
    }
    fn bounds(&self) -> &Bounds {
        &self.inner.bounds
    }
    fn default_state(&self) -> Vec<f64> {
        self.inner.initial.clone()
    }
    fn timestep(&self) -> Option<f64> {
        Some(self.inner.timestep)
    }
    fn instances(&self, x0: &[f64]) -> Box<dyn Instances> {
        let mut copies = MujocoCopies { plant: self.inner.clone(), data: Vec::new(), x: Vec::new() };
        copies.reset(x0);
        Box::new(copies)
    }
}

/// Copies of a MuJoCo plant, each with its own `mjData`.
struct MujocoCopies {
    plant: Arc<Inner>,
    data: Vec<Data>,
    x: Vec<f64>,
}

impl Instances for MujocoCopies {
    fn states(&self) -> &[f64] {
        &self.x
    }

    fn reset(&mut self, x: &[f64]) {
        let nx = self.plant.reads.len();
        let rows = x.len() / nx.max(1);
        self.data.truncate(rows);
        while self.data.len() < rows {
            self.data.push(MjData::new(self.plant.model.clone()));
        }
        self.x.resize(rows * nx, 0.0);
        let plant = &self.plant;
        let each = |(data, (out, x)): (&mut Data, (&mut [f64], &[f64]))| {
            plant.put(data, x);
            plant.observe(data, out);
        };
        let rows_iter = self.data.iter_mut().zip(self.x.chunks_exact_mut(nx).zip(x.chunks_exact(nx)));
        if rows < PARALLEL_ROWS {
            rows_iter.for_each(each);
        } else {
            self.data.par_iter_mut().zip(self.x.par_chunks_exact_mut(nx).zip(x.par_chunks_exact(nx))).for_each(each);
        }
    }

    fn step(&mut self, rows: Option<&[usize]>, u: &[f64], dt: f64, _substeps: usize) {
        let plant = &self.plant;
        let (nx, nu) = (plant.reads.len(), plant.actuators.len());
        let steps = ((dt / plant.timestep).round() as usize).max(1);
        // Each copy's command this step; a copy without one stays where it is.
        let mut command: Vec<Option<&[f64]>> = vec![None; self.data.len()];
        let picked: Vec<usize> = rows.map_or_else(|| (0..self.data.len()).collect(), <[usize]>::to_vec);
        for (&k, u) in picked.iter().zip(u.chunks_exact(nu)) {
            command[k] = Some(u);
        }
        let each = |((data, x), u): Row<'_>| {
            if let Some(u) = u {
                plant.advance(data, u, steps, x);
            }
        };
        if picked.len() < PARALLEL_ROWS {
            self.data.iter_mut().zip(self.x.chunks_exact_mut(nx)).zip(&command).for_each(each);
        } else {
            self.data.par_iter_mut().zip(self.x.par_chunks_exact_mut(nx)).zip(&command).for_each(each);
        }
    }
}

/// One copy's data, its observed state, and its command of the step, if it has one.
type Row<'a> = ((&'a mut Data, &'a mut [f64]), &'a Option<&'a [f64]>);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Pendulum, Rk4};

    fn fixture(name: &str) -> MujocoModel {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mujoco").join(name);
        MujocoModel::load(&path).unwrap()
    }

    fn state(element: Element, name: &str, min: f64, max: f64) -> StateChoice {
        StateChoice { element, name: name.into(), unit: String::new(), min, max }
    }

    fn input(actuator: &str) -> InputChoice {
        InputChoice {
            actuator: actuator.into(),
            name: format!("{actuator}_cmd"),
            unit: String::new(),
            min: None,
            max: None,
        }
    }

    fn pendulum() -> MujocoPlant {
        let states = [
            state(Element::JointVelocity("theta".into()), "theta_dot", -12.0, 12.0),
            state(Element::Joint("theta".into()), "theta", -3.2, 3.2),
        ];
        MujocoPlant::new(&fixture("pendulum.xml"), "pendulum", &states, &[input("torque")]).unwrap()
    }

    #[test]
    fn the_pendulum_model_follows_moldys_own_pendulum_step_for_step() {
        let (mj, own) = (pendulum(), Pendulum::default());
        assert_eq!(mj.bounds().u_min, [-2.0]);
        assert_eq!(mj.bounds().u_max, [2.0], "the bounds come from the actuator's ctrlrange");
        let x0 = [0.3, 0.1, -0.5, 2.0];
        let mut copies = mj.instances(&x0);
        assert_eq!(copies.states(), x0, "a joint's position and velocity are put into the model as given");
        let mut x = x0.to_vec();
        let mut rk = Rk4::new();
        let mut worst: f64 = 0.0;
        for step in 0..500 {
            let u = [(step as f64 * 0.05).sin(), -0.7];
            // 10 ms per sample: ten MuJoCo RK4 steps of 1 ms, ten moldy RK4 steps of 1 ms.
            copies.step(None, &u, 0.01, 1);
            rk.step(&own, &mut x, &u, 0.01, 10);
            for (a, b) in copies.states().iter().zip(&x) {
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst < 1e-8, "MuJoCo and moldy's RK4 pendulum differ by {worst}");
        assert!(x[1].abs() > 0.5, "the pendulum moved: {x:?}");
    }

    #[test]
    fn a_small_swing_has_the_closed_form_period() {
        let states = [state(Element::Joint("swing".into()), "swing", -1.0, 1.0)];
        let plant = MujocoPlant::new(&fixture("hanging.xml"), "hanging", &states, &[input("push")]).unwrap();
        let (l, g): (f64, f64) = (0.8, 9.81);
        let period = std::f64::consts::TAU * (l / g).sqrt();
        let mut copy = plant.instances(&[1e-3]);
        let dt = 0.0005;
        // Upward zero crossings of θ, located by linear interpolation between steps.
        let (mut crossings, mut last, mut t) = (Vec::new(), 1e-3, 0.0);
        while crossings.len() < 4 && t < 20.0 {
            copy.step(None, &[0.0], dt, 1);
            t += dt;
            let now = copy.states()[0];
            if last < 0.0 && now >= 0.0 {
                crossings.push(t - dt * now / (now - last));
            }
            last = now;
        }
        assert_eq!(crossings.len(), 4);
        let measured = (crossings[3] - crossings[0]) / 3.0;
        assert!((measured / period - 1.0).abs() < 1e-5, "period {measured} s, closed form {period} s");
    }

    #[test]
    fn a_damped_rotors_energy_decays_at_the_analytic_rate() {
        let states = [state(Element::JointVelocity("spin".into()), "spin_dot", -10.0, 10.0)];
        let plant = MujocoPlant::new(&fixture("hanging.xml"), "hanging", &states, &[input("twist")]).unwrap();
        let (inertia, damping, w0) = (0.04, 0.02, 3.0);
        let mut copy = plant.instances(&[w0]);
        for k in 1..=20 {
            copy.step(None, &[0.0], 0.1, 1);
            let t = 0.1 * k as f64;
            let energy = 0.5 * inertia * copy.states()[0].powi(2);
            let expect = 0.5 * inertia * w0 * w0 * (-2.0 * damping * t / inertia).exp();
            assert!((energy / expect - 1.0).abs() < 1e-9, "t = {t}: E = {energy}, analytic {expect}");
        }
    }

    #[test]
    fn states_come_in_the_declared_order_and_a_seeded_run_repeats_bit_for_bit() {
        let states = [
            state(Element::Sensor("theta_sensor".into(), 0), "sensed", -4.0, 4.0),
            state(Element::Joint("theta".into()), "theta", -3.2, 3.2),
            state(Element::JointVelocity("theta".into()), "theta_dot", -12.0, 12.0),
        ];
        let plant = MujocoPlant::new(&fixture("pendulum.xml"), "p", &states, &[input("torque")]).unwrap();
        assert_eq!(plant.states().iter().map(|s| s.name).collect::<Vec<_>>(), ["sensed", "theta", "theta_dot"]);
        let run = |seed: u64| {
            let mut rng = crate::util::rng::Rng::new(seed);
            let x0 = plant.sample_states(&mut rng, 3);
            let mut copies = plant.instances(&x0);
            let mut out = copies.states().to_vec();
            for _ in 0..50 {
                let u = plant.sample_inputs(&mut rng, 3);
                copies.step(None, &u, 0.005, 1);
                out.extend_from_slice(copies.states());
            }
            out
        };
        let (a, b) = (run(7), run(7));
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_ne!(a, run(8));
        // The sensor reads the joint after each step (MuJoCo fills it from the state before the step otherwise).
        for row in a.chunks_exact(3) {
            assert_eq!(row[0], row[1], "{row:?}");
        }
        // A partial step advances only the rows named, each under its own command.
        let mut copies = plant.instances(&[0.0, 0.1, 0.0, 0.0, -0.1, 0.0]);
        copies.step(Some(&[1]), &[1.5], 0.005, 1);
        let s = copies.states();
        assert_eq!(&s[..3], &[0.1, 0.1, 0.0]);
        assert!(s[4] != -0.1 && s[5] > 0.0, "{s:?}");
    }

    #[test]
    fn a_tendon_state_is_spread_over_its_joints_and_read_back() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mujoco/stack.xml");
        let model = MujocoModel::load(&path).unwrap();
        let states = [
            state(Element::Tendon("bend".into()), "bend", -1.0, 1.0),
            state(Element::TendonVelocity("bend".into()), "bend_dot", -5.0, 5.0),
        ];
        let plant = MujocoPlant::new(&model, "stack", &states, &[input("bend_motor")]).unwrap();
        let mut copy = plant.instances(&[0.6, -0.3]);
        assert!(
            (copy.states()[0] - 0.6).abs() < 1e-12 && (copy.states()[1] + 0.3).abs() < 1e-12,
            "{:?}",
            copy.states()
        );
        copy.step(None, &[0.5], 0.1, 1);
        assert!(copy.states().iter().all(|v| v.is_finite()));
    }

    #[test]
    fn only_the_library_version_of_the_bindings_is_accepted() {
        assert_eq!(mujoco_version_problem(mujoco_rs::mujoco_version()), None, "the linked library");
        let e = mujoco_version_problem("3.16.0").expect("another version").to_string();
        assert!(e.starts_with("the MuJoCo library loaded is version 3.16.0, moldy's bindings are for 3.17.0"), "{e}");
        assert!(mujoco_version_problem("3.17.0rc1").is_some());
    }

    #[test]
    fn what_a_model_cannot_give_is_named_with_the_names_it_has() {
        let model = fixture("pendulum.xml");
        let bad = |states: &[StateChoice], inputs: &[InputChoice]| {
            MujocoPlant::new(&model, "p", states, inputs).unwrap_err().to_string()
        };
        let theta = state(Element::Joint("theta".into()), "theta", -1.0, 1.0);
        let e = bad(&[state(Element::Joint("elbow".into()), "e", 0.0, 1.0)], &[input("torque")]);
        assert!(e.contains("no joint named `elbow` (joints: theta)"), "{e}");
        let e = bad(std::slice::from_ref(&theta), &[input("thrust")]);
        assert!(e.starts_with("input 0") && e.contains("actuators: torque"), "{e}");
        let e = bad(&[state(Element::Activation("torque".into()), "a", 0.0, 1.0)], &[input("torque")]);
        assert!(e.contains("has no activation"), "{e}");
        let e = bad(&[state(Element::Sensor("theta_sensor".into(), 1), "s", 0.0, 1.0)], &[input("torque")]);
        assert!(e.contains("gives 1 value"), "{e}");
        let wide = InputChoice { max: Some(3.0), ..input("torque") };
        let e = bad(&[theta], &[wide]);
        assert!(e.contains("outside actuator `torque`'s ctrlrange [-2, 2]"), "{e}");
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mujoco");
        let e = MujocoModel::load(&dir.join("broken.xml")).unwrap_err().to_string();
        assert!(e.contains("broken.xml: MuJoCo rejects the model") && e.contains("nonexistent"), "{e}");
        assert_eq!(MujocoModel::load(&dir.join("no_actuators.xml")).unwrap_err(), MujocoError::NoActuators);
    }
}
