//! Plain UDP datagrams, for a robot with no middleware. Every datagram is little-endian:
//!
//! | bytes        | field                                        |
//! |--------------|----------------------------------------------|
//! | 0..4         | magic `MLDY`                                 |
//! | 4            | version, 1                                   |
//! | 5            | kind: 1 = state (robot → moldy), 2 = command |
//! | 6..8         | n, the number of values (u16)                |
//! | 8..16        | sequence number (u64), the sender's count    |
//! | 16..24       | stamp (f64), s, the sender's clock           |
//! | 24..24 + 8 n | the values (f64), in the spec's order        |
//!
//! moldy listens on `listen` and sends commands to `robot`, or, with no `robot` address, to wherever the newest
//! state came from. The emulator binds `robot` and sends its states to `listen`.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use crate::{CommandMsg, ControllerLink, LinkError, RobotLink, StateMsg};

const MAGIC: &[u8; 4] = b"MLDY";
const VERSION: u8 = 1;
/// Kind byte of a state datagram.
pub const STATE: u8 = 1;
/// Kind byte of a command datagram.
pub const COMMAND: u8 = 2;
const HEADER: usize = 24;
/// The largest datagram: a 64 KiB UDP payload holds this many values.
pub const MAX_VALUES: usize = (65_507 - HEADER) / 8;

/// A datagram of `kind` with `values`.
pub fn encode(kind: u8, seq: u64, stamp: f64, values: &[f64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + 8 * values.len());
    out.extend_from_slice(MAGIC);
    out.push(VERSION);
    out.push(kind);
    out.extend_from_slice(&(values.len().min(MAX_VALUES) as u16).to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&stamp.to_le_bytes());
    for v in values.iter().take(MAX_VALUES) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// A decoded datagram: (sequence, stamp, values), checked against the expected kind and value count.
pub fn decode(bytes: &[u8], kind: u8, expected: usize) -> Result<(u64, f64, Vec<f64>), String> {
    if bytes.len() < HEADER {
        return Err(format!("{} bytes, shorter than the {HEADER}-byte header", bytes.len()));
    }
    if &bytes[0..4] != MAGIC {
        return Err(format!("starts with {:?}, not the magic `MLDY`", &bytes[0..4]));
    }
    if bytes[4] != VERSION {
        return Err(format!("version {}, this moldy reads version {VERSION}", bytes[4]));
    }
    if bytes[5] != kind {
        let name = |k: u8| match k {
            STATE => "a state".to_string(),
            COMMAND => "a command".to_string(),
            other => format!("kind {other}"),
        };
        return Err(format!("kind byte {} ({}), expected {}", bytes[5], name(bytes[5]), name(kind)));
    }
    let n = u16::from_le_bytes([bytes[6], bytes[7]]) as usize;
    if n != expected {
        return Err(format!("carries {n} values, the spec declares {expected}"));
    }
    if bytes.len() != HEADER + 8 * n {
        return Err(format!("{} bytes for {n} values, expected {}", bytes.len(), HEADER + 8 * n));
    }
    let word = |at: usize| <[u8; 8]>::try_from(&bytes[at..at + 8]).expect("8 bytes");
    let seq = u64::from_le_bytes(word(8));
    let stamp = f64::from_le_bytes(word(16));
    let values = (0..n).map(|i| f64::from_le_bytes(word(HEADER + 8 * i))).collect();
    Ok((seq, stamp, values))
}

fn bind(addr: SocketAddr, role: &str) -> Result<UdpSocket, LinkError> {
    UdpSocket::bind(addr)
        .map_err(|e| LinkError::Unreachable { what: format!("{role} address udp {addr}"), reason: e.to_string() })
}

/// Receives one datagram, waiting up to `wait` (zero: only what is pending).
fn receive(socket: &UdpSocket, buf: &mut [u8], wait: Duration) -> std::io::Result<Option<(usize, SocketAddr)>> {
    if wait.is_zero() {
        socket.set_nonblocking(true)?;
    } else {
        socket.set_nonblocking(false)?;
        socket.set_read_timeout(Some(wait))?;
    }
    match socket.recv_from(buf) {
        Ok(got) => Ok(Some(got)),
        Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(None),
        // A command sent to a port nobody listens on comes back as a refusal on the next receive: no state came.
        Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(None),
        Err(e) => Err(e),
    }
}

/// moldy's side: states in on `listen`, commands out.
pub struct UdpController {
    socket: UdpSocket,
    listen: SocketAddr,
    robot: Option<SocketAddr>,
    states: usize,
    received: u64,
    seq: u64,
    buf: Vec<u8>,
}

impl UdpController {
    /// Binds `listen`; commands go to `robot`, or to the sender of the newest state. `states` is the number of
    /// values a state datagram must carry.
    pub fn bind(listen: SocketAddr, robot: Option<SocketAddr>, states: usize) -> Result<Self, LinkError> {
        let socket = bind(listen, "moldy's listen")?;
        let listen = socket.local_addr().unwrap_or(listen);
        Ok(Self { socket, listen, robot, states, received: 0, seq: 0, buf: vec![0; 65_536] })
    }

    /// The bound address (with the port the OS chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.listen
    }
}

impl ControllerLink for UdpController {
    fn describe(&self) -> String {
        match self.robot {
            Some(r) => format!("udp {} ⇄ {r}", self.listen),
            None => format!("udp {}", self.listen),
        }
    }

    fn next_state(&mut self, wait: Duration) -> Result<Option<StateMsg>, LinkError> {
        let lost = |e: std::io::Error| LinkError::Lost { what: format!("udp {}", self.listen), reason: e.to_string() };
        let mut newest = None;
        let mut wait = wait;
        while let Some((len, from)) = receive(&self.socket, &mut self.buf, wait).map_err(lost)? {
            let received = Instant::now();
            wait = Duration::ZERO;
            let (_, stamp, values) = decode(&self.buf[..len], STATE, self.states)
                .map_err(|reason| LinkError::Malformed { where_: format!("state datagram from {from}"), reason })?;
            if self.robot.is_none() || newest.is_none() {
                self.robot.get_or_insert(from);
            }
            self.received += 1;
            newest = Some(StateMsg { seq: self.received, stamp, received, values });
        }
        Ok(newest)
    }

    fn send_command(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        let Some(robot) = self.robot else {
            // No robot address yet and no state to answer: nobody to command.
            return Ok(());
        };
        self.seq += 1;
        self.socket
            .send_to(&encode(COMMAND, self.seq, stamp, values), robot)
            .map_err(|e| LinkError::Lost { what: format!("udp command to {robot}"), reason: e.to_string() })?;
        Ok(())
    }
}

/// The robot's side: binds `bind` (port 0 for any), states out to moldy's `controller` address, commands in.
pub struct UdpRobot {
    socket: UdpSocket,
    controller: SocketAddr,
    inputs: usize,
    seq: u64,
    buf: Vec<u8>,
}

impl UdpRobot {
    pub fn bind(bind_to: SocketAddr, controller: SocketAddr, inputs: usize) -> Result<Self, LinkError> {
        let socket = bind(bind_to, "the robot's")?;
        Ok(Self { socket, controller, inputs, seq: 0, buf: vec![0; 65_536] })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }
}

impl RobotLink for UdpRobot {
    fn describe(&self) -> String {
        format!("udp → {}", self.controller)
    }

    fn latest_command(&mut self) -> Result<Option<CommandMsg>, LinkError> {
        let mut newest = None;
        let what = || format!("udp from {}", self.controller);
        while let Some((len, from)) = receive(&self.socket, &mut self.buf, Duration::ZERO)
            .map_err(|e| LinkError::Lost { what: what(), reason: e.to_string() })?
        {
            let received = Instant::now();
            let (_, stamp, values) = decode(&self.buf[..len], COMMAND, self.inputs)
                .map_err(|reason| LinkError::Malformed { where_: format!("command datagram from {from}"), reason })?;
            newest = Some(CommandMsg { stamp, received, values });
        }
        Ok(newest)
    }

    fn send_state(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        self.seq += 1;
        // A controller not yet listening refuses the datagram; the robot keeps publishing regardless.
        match self.socket.send_to(&encode(STATE, self.seq, stamp, values), self.controller) {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(LinkError::Lost { what: format!("udp state to {}", self.controller), reason: e.to_string() }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loopback() -> SocketAddr {
        "127.0.0.1:0".parse().expect("address")
    }

    #[test]
    fn the_header_is_the_documented_24_bytes_and_python_struct_layout() {
        // The same bytes as Python's struct.pack('<4sBBHQd2d', b'MLDY', 1, 1, 2, 7, 1.5, 0.25, -2.0).
        let d = encode(STATE, 7, 1.5, &[0.25, -2.0]);
        let mut expected = b"MLDY".to_vec();
        expected.extend_from_slice(&[1, 1, 2, 0]);
        expected.extend_from_slice(&7u64.to_le_bytes());
        expected.extend_from_slice(&1.5f64.to_le_bytes());
        expected.extend_from_slice(&0.25f64.to_le_bytes());
        expected.extend_from_slice(&(-2.0f64).to_le_bytes());
        assert_eq!(d, expected);
        assert_eq!(decode(&d, STATE, 2), Ok((7, 1.5, vec![0.25, -2.0])));
    }

    #[test]
    fn a_datagram_that_does_not_fit_is_refused_with_the_reason() {
        let d = encode(STATE, 1, 0.0, &[1.0, 2.0, 3.0]);
        assert!(decode(&d, STATE, 2).unwrap_err().contains("carries 3 values, the spec declares 2"));
        assert!(decode(&d, COMMAND, 3).unwrap_err().contains("kind byte 1 (a state), expected a command"));
        assert!(decode(&d[..30], STATE, 3).unwrap_err().contains("30 bytes for 3 values"));
        assert!(decode(b"short", STATE, 3).unwrap_err().contains("shorter than"));
        let mut bad = d.clone();
        bad[0] = b'X';
        assert!(decode(&bad, STATE, 3).unwrap_err().contains("magic"));
    }

    #[test]
    fn states_and_commands_cross_loopback_and_only_the_newest_state_is_kept() {
        let mut ctl = UdpController::bind(loopback(), None, 2).expect("bind");
        let mut robot = UdpRobot::bind(loopback(), ctl.local_addr(), 1).expect("bind");
        // No state yet: nothing to answer, nothing fails.
        assert_eq!(ctl.next_state(Duration::from_millis(20)).expect("wait"), None);
        ctl.send_command(0.0, &[9.0]).expect("no robot yet is not an error");
        for k in 0..3 {
            robot.send_state(k as f64, &[k as f64, -(k as f64)]).expect("send");
        }
        std::thread::sleep(Duration::from_millis(50));
        let s = ctl.next_state(Duration::from_millis(500)).expect("recv").expect("a state");
        assert_eq!((s.stamp, s.values.clone(), s.seq), (2.0, vec![2.0, -2.0], 3));
        ctl.send_command(2.5, &[0.75]).expect("send");
        let mut got = None;
        for _ in 0..100 {
            got = robot.latest_command().expect("recv");
            if got.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let c = got.expect("the command arrives within 0.5 s");
        assert_eq!((c.stamp, c.values), (2.5, vec![0.75]));
    }

    #[test]
    fn a_state_of_the_wrong_length_is_malformed_naming_the_sender() {
        let mut ctl = UdpController::bind(loopback(), None, 2).expect("bind");
        let mut robot = UdpRobot::bind(loopback(), ctl.local_addr(), 1).expect("bind");
        robot.send_state(0.0, &[1.0, 2.0, 3.0]).expect("send");
        match ctl.next_state(Duration::from_millis(500)) {
            Err(LinkError::Malformed { where_, reason }) => {
                assert!(where_.starts_with("state datagram from 127.0.0.1:"), "{where_}");
                assert!(reason.contains("carries 3 values, the spec declares 2"), "{reason}");
            }
            other => panic!("expected a malformed state, got {other:?}"),
        }
    }

    #[test]
    fn an_address_in_use_cannot_be_bound() {
        let a = UdpController::bind(loopback(), None, 1).expect("bind");
        match UdpController::bind(a.local_addr(), None, 1) {
            Err(LinkError::Unreachable { what, .. }) => assert!(what.contains("listen address"), "{what}"),
            other => panic!("expected a bind error, got {:?}", other.map(|c| c.describe())),
        }
    }
}
