//! Where a robot's signals sit in its messages: the message type of a topic and, per signal, a field path such as
//! `data[3]` or `position[1]`. ROS 1 and ROS 2 links convert their wire messages to and from [`Arrays`]; the
//! layout picks the signals out of them, or fills them with a command.

use crate::LinkError;

/// The message types a link reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MsgType {
    /// `std_msgs/Float64MultiArray`: one `data` array (the layout's dimensions are left empty).
    Float64MultiArray,
    /// `sensor_msgs/JointState`: a header, joint names, and `position`, `velocity` and `effort` arrays.
    JointState,
}

impl MsgType {
    /// The type from its ROS name, with or without `/msg/` (`std_msgs/msg/Float64MultiArray` is ROS 2's spelling).
    pub fn parse(name: &str) -> Option<Self> {
        match name.replace("/msg/", "/").as_str() {
            "std_msgs/Float64MultiArray" => Some(Self::Float64MultiArray),
            "sensor_msgs/JointState" => Some(Self::JointState),
            _ => None,
        }
    }

    /// The ROS 1 name (`std_msgs/Float64MultiArray`).
    pub fn ros1_name(self) -> &'static str {
        match self {
            Self::Float64MultiArray => "std_msgs/Float64MultiArray",
            Self::JointState => "sensor_msgs/JointState",
        }
    }

    /// The ROS 2 name (`std_msgs/msg/Float64MultiArray`).
    pub fn ros2_name(self) -> &'static str {
        match self {
            Self::Float64MultiArray => "std_msgs/msg/Float64MultiArray",
            Self::JointState => "sensor_msgs/msg/JointState",
        }
    }

    /// The names `parse` accepts, for messages.
    pub const SUPPORTED: &'static str = "std_msgs/Float64MultiArray, sensor_msgs/JointState";

    fn arrays(self) -> &'static [Array] {
        match self {
            Self::Float64MultiArray => &[Array::Data],
            Self::JointState => &[Array::Position, Array::Velocity, Array::Effort],
        }
    }
}

/// A numeric array of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Array {
    Data,
    Position,
    Velocity,
    Effort,
}

impl Array {
    fn name(self) -> &'static str {
        match self {
            Self::Data => "data",
            Self::Position => "position",
            Self::Velocity => "velocity",
            Self::Effort => "effort",
        }
    }
}

/// One signal's place: element `index` of `array`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub array: Array,
    pub index: usize,
}

impl Field {
    /// `data[3]`, `position[0]`, … for a message of type `msg`.
    pub fn parse(msg: MsgType, path: &str) -> Result<Self, String> {
        let allowed = || msg.arrays().iter().map(|a| format!("{}[i]", a.name())).collect::<Vec<_>>().join(", ");
        let path = path.trim();
        let (name, rest) = path
            .split_once('[')
            .ok_or_else(|| format!("`{path}` is not a field path; {} has {}", msg.ros1_name(), allowed()))?;
        let index = rest
            .strip_suffix(']')
            .and_then(|i| i.trim().parse::<usize>().ok())
            .ok_or_else(|| format!("`{path}`: the index in brackets must be a whole number, as in `{name}[0]`"))?;
        let array = msg
            .arrays()
            .iter()
            .copied()
            .find(|a| a.name() == name.trim())
            .ok_or_else(|| format!("`{path}`: {} has no array `{name}`; it has {}", msg.ros1_name(), allowed()))?;
        Ok(Self { array, index })
    }

    /// The path as written (`position[1]`).
    pub fn path(&self) -> String {
        format!("{}[{}]", self.array.name(), self.index)
    }
}

/// A message's content, whatever its type: the arrays it has and its header stamp, if any.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Arrays {
    /// The header stamp, s (JointState).
    pub stamp: Option<f64>,
    /// Joint names (JointState).
    pub names: Vec<String>,
    pub data: Vec<f64>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl Arrays {
    fn get(&self, array: Array) -> &[f64] {
        match array {
            Array::Data => &self.data,
            Array::Position => &self.position,
            Array::Velocity => &self.velocity,
            Array::Effort => &self.effort,
        }
    }

    fn get_mut(&mut self, array: Array) -> &mut Vec<f64> {
        match array {
            Array::Data => &mut self.data,
            Array::Position => &mut self.position,
            Array::Velocity => &mut self.velocity,
            Array::Effort => &mut self.effort,
        }
    }
}

/// A topic, its message type, and where each signal (in the spec's order) sits in it.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicLayout {
    pub topic: String,
    pub msg_type: MsgType,
    pub fields: Vec<Field>,
    /// The signals' names: a JointState command carries them as joint names.
    pub names: Vec<String>,
    /// Take the state's time from the header stamp (JointState) instead of the receive time.
    pub header_stamp: bool,
}

impl TopicLayout {
    /// A layout from the type's name and one field path per signal; `Err` says what is wrong with which.
    pub fn new(
        topic: &str,
        msg_type: &str,
        fields: &[String],
        names: &[String],
        header_stamp: bool,
    ) -> Result<Self, String> {
        let msg = MsgType::parse(msg_type)
            .ok_or_else(|| format!("message type `{msg_type}` is not one a link reads; use {}", MsgType::SUPPORTED))?;
        if header_stamp && msg != MsgType::JointState {
            return Err(format!("{} has no header to take a stamp from", msg.ros1_name()));
        }
        let fields = fields.iter().map(|f| Field::parse(msg, f)).collect::<Result<Vec<_>, _>>()?;
        Ok(Self { topic: topic.to_string(), msg_type: msg, fields, names: names.to_vec(), header_stamp })
    }

    /// The default layout of `n` signals: `data[0..n]` of a Float64MultiArray.
    pub fn data_array(topic: &str, names: &[String]) -> Self {
        Self {
            topic: topic.to_string(),
            msg_type: MsgType::Float64MultiArray,
            fields: (0..names.len()).map(|index| Field { array: Array::Data, index }).collect(),
            names: names.to_vec(),
            header_stamp: false,
        }
    }

    /// The signals out of a received message; a field beyond its array is `Malformed`, naming topic and field.
    pub fn extract(&self, message: &Arrays) -> Result<Vec<f64>, LinkError> {
        self.fields
            .iter()
            .map(|f| {
                let array = message.get(f.array);
                array.get(f.index).copied().ok_or_else(|| LinkError::Malformed {
                    where_: format!("topic {} field {}", self.topic, f.path()),
                    reason: format!("the message's `{}` has {} values", f.array.name(), array.len()),
                })
            })
            .collect()
    }

    /// A message carrying `values` (in the spec's order) at their fields; elements no field names are 0.
    pub fn fill(&self, values: &[f64], stamp: f64) -> Arrays {
        let mut out = Arrays::default();
        for (f, &v) in self.fields.iter().zip(values) {
            let array = out.get_mut(f.array);
            if array.len() <= f.index {
                array.resize(f.index + 1, 0.0);
            }
            array[f.index] = v;
        }
        if self.msg_type == MsgType::JointState {
            out.stamp = Some(stamp);
            // JointState's arrays are per joint: pad the named ones to one length and name the joints.
            let joints = [&out.position, &out.velocity, &out.effort].iter().map(|a| a.len()).max().unwrap_or(0);
            for a in [&mut out.position, &mut out.velocity, &mut out.effort] {
                if !a.is_empty() {
                    a.resize(joints, 0.0);
                }
            }
            out.names =
                (0..joints).map(|j| self.names.get(j).cloned().unwrap_or_else(|| format!("joint{j}"))).collect();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("s{i}")).collect()
    }

    #[test]
    fn field_paths_parse_for_their_message_type_only() {
        let msg = MsgType::parse("sensor_msgs/msg/JointState").expect("ROS 2 spelling");
        assert_eq!(Field::parse(msg, "velocity[2]"), Ok(Field { array: Array::Velocity, index: 2 }));
        assert!(Field::parse(msg, "data[0]").unwrap_err().contains("has no array `data`; it has position[i]"));
        assert!(Field::parse(MsgType::Float64MultiArray, "data[x]").unwrap_err().contains("whole number"));
        assert!(Field::parse(MsgType::Float64MultiArray, "data").unwrap_err().contains("not a field path"));
        assert!(TopicLayout::new("/a", "geometry_msgs/Twist", &[], &[], false).unwrap_err().contains("not one"));
        assert!(TopicLayout::new("/a", "std_msgs/Float64MultiArray", &[], &[], true).unwrap_err().contains("header"));
    }

    #[test]
    fn extract_picks_the_fields_and_names_topic_and_field_when_one_is_missing() {
        let fields: Vec<String> = ["position[1]", "velocity[0]"].iter().map(|s| s.to_string()).collect();
        let layout = TopicLayout::new("/joints", "sensor_msgs/JointState", &fields, &names(2), true).expect("ok");
        let m = Arrays { position: vec![0.1, 0.2], velocity: vec![3.0], ..Default::default() };
        assert_eq!(layout.extract(&m).expect("fits"), vec![0.2, 3.0]);
        let short = Arrays { position: vec![0.1], velocity: vec![3.0], ..Default::default() };
        match layout.extract(&short) {
            Err(LinkError::Malformed { where_, reason }) => {
                assert_eq!(where_, "topic /joints field position[1]");
                assert_eq!(reason, "the message's `position` has 1 values");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn fill_is_the_inverse_of_extract_and_pads_joint_arrays() {
        let fields: Vec<String> = ["effort[2]", "effort[0]"].iter().map(|s| s.to_string()).collect();
        let layout = TopicLayout::new("/cmd", "sensor_msgs/JointState", &fields, &names(3), false).expect("ok");
        let m = layout.fill(&[5.0, 7.0], 12.5);
        assert_eq!(m.effort, vec![7.0, 0.0, 5.0]);
        assert_eq!(m.names, vec!["s0", "s1", "s2"]);
        assert_eq!(m.stamp, Some(12.5));
        assert_eq!(layout.extract(&m).expect("round trip"), vec![5.0, 7.0]);
        let d = TopicLayout::data_array("/c", &names(3));
        assert_eq!(d.fill(&[1.0, 2.0, 3.0], 0.0).data, vec![1.0, 2.0, 3.0]);
    }
}
