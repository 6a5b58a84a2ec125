//! The spec's link section as an open link: moldy's side for `moldy live`, the robot's side for `moldy emulate`.

use std::net::SocketAddr;
use std::time::Duration;

use moldy_links::{ControllerLink, RobotLink, TopicLayout};

use super::error::LiveError;
use crate::plant::Robot;
use crate::spec::{LinkSpec, LiveSpec, Ros1LinkSpec, Ros2LinkSpec};

fn address(text: &str, field: &str) -> Result<SocketAddr, LiveError> {
    text.parse().map_err(|e| LiveError::Setup(format!("`live.link.{field}`: `{text}` is not host:port ({e})")))
}

/// The master URI: the spec's, else `ROS_MASTER_URI`, else the local default.
fn master(r: &Ros1LinkSpec) -> String {
    if !r.master.is_empty() {
        return r.master.clone();
    }
    std::env::var("ROS_MASTER_URI").ok().filter(|m| !m.is_empty()).unwrap_or_else(|| "http://127.0.0.1:11311".into())
}

/// A link's topic checked against the robot's signal `names`; `field` names it in the message.
fn layout(t: &crate::spec::TopicSpec, names: &[String], field: &str) -> Result<TopicLayout, LiveError> {
    t.layout(names).map_err(|e| LiveError::Setup(format!("`live.link.{field}`: {e}")))
}

fn ros1_config(r: &Ros1LinkSpec, robot: &Robot, node: &str) -> Result<moldy_links::ros1::Ros1Config, LiveError> {
    Ok(moldy_links::ros1::Ros1Config {
        master: master(r),
        node: node.to_string(),
        state: layout(&r.state, &robot.state_names(), "state")?,
        command: layout(&r.command, &robot.input_names(), "command")?,
    })
}

fn ros2_config(r: &Ros2LinkSpec, robot: &Robot) -> Result<moldy_links::ros2::Ros2Config, LiveError> {
    let mut config = moldy_links::ros2::Ros2Config::new(
        r.domain_id,
        layout(&r.state, &robot.state_names(), "state")?,
        layout(&r.command, &robot.input_names(), "command")?,
    );
    config.interfaces = r
        .interfaces
        .iter()
        .map(|a| a.parse().map_err(|e| LiveError::Setup(format!("`live.link.interfaces`: `{a}`: {e}"))))
        .collect::<Result<_, _>>()?;
    Ok(config)
}

/// moldy's side of the link.
pub fn controller_link(live: &LiveSpec, robot: &Robot) -> Result<Box<dyn ControllerLink>, LiveError> {
    let timeout = Duration::from_secs_f64(live.connect_timeout);
    Ok(match &live.link {
        LinkSpec::Udp(u) => {
            let robot_addr = if u.robot.is_empty() { None } else { Some(address(&u.robot, "robot")?) };
            Box::new(
                moldy_links::udp::UdpController::bind(address(&u.listen, "listen")?, robot_addr, robot.state_dim())
                    .map_err(LiveError::Link)?,
            )
        }
        LinkSpec::Ros1(r) => {
            let config = ros1_config(r, robot, &r.node)?;
            Box::new(moldy_links::ros1::Ros1Controller::connect(&config, timeout).map_err(LiveError::Link)?)
        }
        LinkSpec::Ros2(r) => {
            let config = ros2_config(r, robot)?;
            Box::new(moldy_links::ros2::Ros2Controller::connect(&config, timeout).map_err(LiveError::Link)?)
        }
    })
}

/// The robot's side of the same link, for the emulator.
pub fn robot_link(live: &LiveSpec, robot: &Robot) -> Result<Box<dyn RobotLink>, LiveError> {
    let timeout = Duration::from_secs_f64(live.connect_timeout);
    Ok(match &live.link {
        LinkSpec::Udp(u) => {
            let bind =
                if u.robot.is_empty() { "127.0.0.1:0".parse().expect("address") } else { address(&u.robot, "robot")? };
            Box::new(
                moldy_links::udp::UdpRobot::bind(bind, address(&u.listen, "listen")?, robot.input_dim())
                    .map_err(LiveError::Link)?,
            )
        }
        LinkSpec::Ros1(r) => {
            let config = ros1_config(r, robot, &format!("{}_emulator", r.node))?;
            Box::new(moldy_links::ros1::Ros1Robot::connect(&config, timeout).map_err(LiveError::Link)?)
        }
        // The robot side publishes whether or not a controller listens yet: no discovery wait.
        LinkSpec::Ros2(r) => {
            let config = ros2_config(r, robot)?;
            Box::new(moldy_links::ros2::Ros2Robot::connect(&config, Duration::ZERO).map_err(LiveError::Link)?)
        }
    })
}
