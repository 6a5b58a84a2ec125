//! Live section of the spec: how `moldy live` reaches the robot (the link and its topics or addresses), the safety
//! rules of the loop (watchdog, bounds, safe command, holds, rate limit), and the emulator that `moldy emulate`
//! runs behind the same link with hardware effects (noise, delays, actuator lag and saturation, parameter
//! mismatch, dropped messages).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::data::StampSource;
use super::tagged::tagged_enum;

/// The live control loop and its safety rules; the rate, horizon, filter and reference come from `control`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LiveSpec {
    /// How the robot is reached.
    pub link: LinkSpec,
    /// Seconds to wait for the link and the robot's first state before giving up (exit 2, nothing recorded).
    pub connect_timeout: f64,
    /// The watchdog: no fresh state for this many control periods sends the safe command and stops.
    pub stale_periods: usize,
    /// A state further outside its declared bounds than this fraction of its range stops the loop the same way.
    pub bounds_margin: f64,
    /// The command sent while holding at the start and the end, and on every stop; one value per input. Empty:
    /// each input's value nearest zero within its bounds (vented chambers, no torque).
    pub safe_command: Vec<f64>,
    /// Seconds of the safe command before control starts (the robot settles, the link proves itself).
    pub hold_start: f64,
    /// Seconds of the safe command after control ends or stops.
    pub hold_end: f64,
    /// The largest change of each input per second, one value per input; empty: no limit.
    pub rate_limit: Vec<f64>,
    /// Plan from the model's prediction of the state one period ahead, when the command lands, instead of from the
    /// measured state (a learned model's NEMPC only; the PID acts on the measurement).
    pub delay_compensation: bool,
}

impl Default for LiveSpec {
    fn default() -> Self {
        Self {
            link: LinkSpec::default(),
            connect_timeout: 5.0,
            stale_periods: 3,
            bounds_margin: 0.1,
            safe_command: Vec::new(),
            hold_start: 2.0,
            hold_end: 2.0,
            rate_limit: Vec::new(),
            delay_compensation: true,
        }
    }
}

/// A link to the robot, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LinkSpec {
    /// Plain UDP datagrams (the layout is in the README).
    Udp(UdpLinkSpec),
    /// Native ROS 1: a master, topics and fields.
    Ros1(Ros1LinkSpec),
    /// Native ROS 2: a DDS participant in the robot's domain, topics and fields.
    Ros2(Ros2LinkSpec),
}

tagged_enum!(LinkSpec, "kind", {
    "udp" => Udp(UdpLinkSpec),
    "ros1" => Ros1(Ros1LinkSpec),
    "ros2" => Ros2(Ros2LinkSpec),
});

impl Default for LinkSpec {
    fn default() -> Self {
        LinkSpec::Udp(UdpLinkSpec::default())
    }
}

/// UDP addresses: moldy listens on `listen`; the robot (or the emulator) on `robot`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct UdpLinkSpec {
    /// Where moldy receives states, `host:port`.
    pub listen: String,
    /// Where commands go, `host:port`; empty: back to wherever the newest state came from.
    pub robot: String,
}

impl Default for UdpLinkSpec {
    fn default() -> Self {
        Self { listen: "127.0.0.1:47000".into(), robot: "127.0.0.1:47001".into() }
    }
}

/// A ROS 1 master and the two topics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Ros1LinkSpec {
    /// The master's URI; empty: `ROS_MASTER_URI`, else `http://127.0.0.1:11311`.
    pub master: String,
    /// This node's name.
    pub node: String,
    /// Where the robot publishes its state.
    pub state: TopicSpec,
    /// Where moldy publishes commands.
    pub command: TopicSpec,
}

impl Default for Ros1LinkSpec {
    fn default() -> Self {
        Self {
            master: String::new(),
            node: "/moldy".into(),
            state: TopicSpec { topic: "/robot/state".into(), ..TopicSpec::default() },
            command: TopicSpec { topic: "/robot/command".into(), ..TopicSpec::default() },
        }
    }
}

/// A ROS 2 domain and the two topics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2LinkSpec {
    /// The robot's `ROS_DOMAIN_ID`.
    pub domain_id: u16,
    /// Addresses of the local interfaces discovery may use (empty: all); `[127.0.0.1]` keeps it on this host.
    pub interfaces: Vec<String>,
    /// Where the robot publishes its state (`std_msgs/msg/Float64MultiArray` or `sensor_msgs/msg/JointState`).
    pub state: TopicSpec,
    /// Where moldy publishes commands.
    pub command: TopicSpec,
}

impl Default for Ros2LinkSpec {
    fn default() -> Self {
        Self {
            domain_id: 0,
            interfaces: Vec::new(),
            state: TopicSpec { topic: "/robot/state".into(), ..TopicSpec::default() },
            command: TopicSpec { topic: "/robot/command".into(), ..TopicSpec::default() },
        }
    }
}

/// A topic, its message type, and the field of each signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TopicSpec {
    pub topic: String,
    /// `std_msgs/Float64MultiArray` or `sensor_msgs/JointState`.
    #[serde(rename = "type")]
    pub msg_type: String,
    /// One field path per signal in the robot's order (`data[0]`, `position[1]`, `velocity[1]`); empty: `data[i]`
    /// for signal i.
    pub fields: Vec<String>,
    /// The state's time: `receive` (when it arrived) or `header` (the message's header stamp, JointState).
    pub stamp: StampSource,
}

impl Default for TopicSpec {
    fn default() -> Self {
        Self {
            topic: String::new(),
            msg_type: "std_msgs/Float64MultiArray".into(),
            fields: Vec::new(),
            stamp: StampSource::Receive,
        }
    }
}

/// The plant that `moldy emulate` runs in real time behind the link: the spec's simulator with hardware effects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorSpec {
    /// Physics steps per second of real time (default: 1000 RK4 steps, or a MuJoCo model's own timestep).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub physics_rate: Option<f64>,
    /// States published per second.
    pub state_rate: f64,
    /// Standard deviation of the Gaussian noise on every published state, in the state's unit.
    pub sensor_noise: f64,
    /// Seconds between a state being true and its message leaving.
    pub measurement_delay: f64,
    /// Seconds between a command arriving and the actuator starting to follow it.
    pub actuation_delay: f64,
    /// Time constant of the actuator's first-order lag, s (0 = none).
    pub actuator_lag: f64,
    /// The actuator's own limits, one `[min, max]` per input; empty: the declared input bounds.
    pub saturation: Vec<[f64; 2]>,
    /// Every physical parameter of the plant off by up to ± this many percent (drawn once, uniformly).
    pub vary_params_percent: f64,
    /// The probability that a state message is lost.
    pub drop_probability: f64,
    /// Seconds to run; 0: until stopped (Ctrl-C or SIGTERM).
    pub duration: f64,
}

impl Default for EmulatorSpec {
    fn default() -> Self {
        Self {
            physics_rate: None,
            state_rate: 100.0,
            sensor_noise: 0.0,
            measurement_delay: 0.0,
            actuation_delay: 0.0,
            actuator_lag: 0.0,
            saturation: Vec::new(),
            vary_params_percent: 0.0,
            drop_probability: 0.0,
            duration: 0.0,
        }
    }
}

impl TopicSpec {
    /// The checked layout of this topic for `names` (the signals in order): `Err` says what is wrong.
    pub fn layout(&self, names: &[String]) -> Result<moldy_links::TopicLayout, String> {
        if self.topic.trim().is_empty() {
            return Err("needs a topic name".into());
        }
        let fields: Vec<String> = if self.fields.is_empty() {
            (0..names.len()).map(|i| format!("data[{i}]")).collect()
        } else if self.fields.len() != names.len() {
            return Err(format!(
                "`fields` names {} fields for the {} signals ({})",
                self.fields.len(),
                names.len(),
                names.join(", ")
            ));
        } else {
            self.fields.clone()
        };
        moldy_links::TopicLayout::new(&self.topic, &self.msg_type, &fields, names, self.stamp == StampSource::Header)
    }
}

impl LiveSpec {
    /// The safe command: as given, or each input's value nearest zero within its bounds.
    pub fn safe_command(&self, robot: &crate::plant::Robot) -> Vec<f64> {
        if !self.safe_command.is_empty() {
            return self.safe_command.clone();
        }
        let b = &robot.bounds;
        b.u_min.iter().zip(&b.u_max).map(|(&lo, &hi)| 0.0f64.clamp(lo, hi)).collect()
    }

    /// Problems of this section for `robot`, as (field, message).
    pub fn problems(&self, robot: &crate::plant::Robot) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut fail = |field: &str, message: String| out.push((format!("live.{field}"), message));
        if !(self.connect_timeout.is_finite() && self.connect_timeout > 0.0) {
            fail("connect_timeout", format!("must be a positive number of seconds, got {}", self.connect_timeout));
        }
        if self.stale_periods == 0 {
            fail("stale_periods", "must be at least 1".into());
        }
        for (field, v) in
            [("bounds_margin", self.bounds_margin), ("hold_start", self.hold_start), ("hold_end", self.hold_end)]
        {
            if !(v.is_finite() && v >= 0.0) {
                fail(field, format!("must be zero or positive, got {v}"));
            }
        }
        let nu = robot.input_dim();
        let inputs = robot.input_names().join(", ");
        if !self.safe_command.is_empty() {
            if self.safe_command.len() != nu {
                fail("safe_command", format!("needs one value per input ({inputs}), got {}", self.safe_command.len()));
            } else {
                let b = &robot.bounds;
                for (j, &v) in self.safe_command.iter().enumerate() {
                    if !(v >= b.u_min[j] && v <= b.u_max[j]) {
                        fail(
                            &format!("safe_command.{j}"),
                            format!(
                                "{v} is outside the bounds [{}, {}] of `{}`",
                                b.u_min[j], b.u_max[j], robot.inputs[j].name
                            ),
                        );
                    }
                }
            }
        }
        if !self.rate_limit.is_empty() {
            if self.rate_limit.len() != nu {
                fail("rate_limit", format!("needs one value per input ({inputs}), got {}", self.rate_limit.len()));
            }
            for (j, &v) in self.rate_limit.iter().enumerate() {
                if !(v.is_finite() && v > 0.0) {
                    fail(&format!("rate_limit.{j}"), format!("must be a positive change per second, got {v}"));
                }
            }
        }
        match &self.link {
            LinkSpec::Udp(u) => {
                if let Err(e) = u.listen.parse::<std::net::SocketAddr>() {
                    fail("link.listen", format!("`{}` is not a `host:port` address: {e}", u.listen));
                }
                if !u.robot.is_empty() {
                    if let Err(e) = u.robot.parse::<std::net::SocketAddr>() {
                        fail("link.robot", format!("`{}` is not a `host:port` address: {e}", u.robot));
                    }
                }
            }
            LinkSpec::Ros1(r) => {
                if !r.master.is_empty() && !r.master.starts_with("http://") {
                    fail("link.master", format!("`{}` is not a master URI such as http://127.0.0.1:11311", r.master));
                }
                topic_problems(&mut fail, &r.state, &r.command, robot);
            }
            LinkSpec::Ros2(r) => {
                if r.domain_id > 232 {
                    fail("link.domain_id", format!("{} is not a ROS 2 domain (0 to 232)", r.domain_id));
                }
                for (i, a) in r.interfaces.iter().enumerate() {
                    if let Err(e) = a.parse::<std::net::IpAddr>() {
                        fail(&format!("link.interfaces.{i}"), format!("`{a}` is not an IP address: {e}"));
                    }
                }
                topic_problems(&mut fail, &r.state, &r.command, robot);
            }
        }
        out
    }
}

/// The problems of a ROS link's two topics.
fn topic_problems(
    fail: &mut impl FnMut(&str, String),
    state: &TopicSpec,
    command: &TopicSpec,
    robot: &crate::plant::Robot,
) {
    if let Err(e) = state.layout(&robot.state_names()) {
        fail("link.state", e);
    }
    if let Err(e) = command.layout(&robot.input_names()) {
        fail("link.command", e);
    }
    if command.stamp == StampSource::Header {
        fail("link.command.stamp", "applies to states only; a JointState command always carries its stamp".into());
    }
}

/// Physics steps per second of an ODE plant's emulation when the spec gives no rate.
const ODE_PHYSICS_RATE: f64 = 1000.0;

impl EmulatorSpec {
    /// The physics rate, Hz, for a plant whose simulator steps every `timestep` s (None: an ODE plant).
    pub fn physics_rate(&self, timestep: Option<f64>) -> f64 {
        self.physics_rate.unwrap_or_else(|| timestep.map_or(ODE_PHYSICS_RATE, |t| 1.0 / t))
    }

    /// Problems of this section for `robot`, whose simulator steps every `timestep` s, as (field, message).
    pub fn problems(&self, robot: &crate::plant::Robot, timestep: Option<f64>) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut fail = |field: &str, message: String| out.push((format!("emulator.{field}"), message));
        let physics_rate = self.physics_rate(timestep);
        for (field, v) in [("physics_rate", physics_rate), ("state_rate", self.state_rate)] {
            if !(v.is_finite() && v > 0.0) {
                fail(field, format!("must be a positive rate, Hz, got {v}"));
            }
        }
        if self.state_rate > physics_rate {
            fail("state_rate", format!("cannot exceed `physics_rate` ({} > {physics_rate})", self.state_rate));
        }
        for (field, v) in [
            ("sensor_noise", self.sensor_noise),
            ("measurement_delay", self.measurement_delay),
            ("actuation_delay", self.actuation_delay),
            ("actuator_lag", self.actuator_lag),
            ("duration", self.duration),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                fail(field, format!("must be zero or positive, got {v}"));
            }
        }
        if !(0.0..100.0).contains(&self.vary_params_percent) {
            fail("vary_params_percent", format!("must be in [0, 100), got {}", self.vary_params_percent));
        }
        if !(0.0..1.0).contains(&self.drop_probability) {
            fail("drop_probability", format!("must be in [0, 1), got {}", self.drop_probability));
        }
        if !self.saturation.is_empty() && self.saturation.len() != robot.input_dim() {
            fail(
                "saturation",
                format!(
                    "needs one [min, max] per input ({}), got {}",
                    robot.input_names().join(", "),
                    self.saturation.len()
                ),
            );
        }
        for (j, [lo, hi]) in self.saturation.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                fail(&format!("saturation.{j}"), format!("needs finite limits with min < max, got [{lo}, {hi}]"));
            }
        }
        out
    }
}
