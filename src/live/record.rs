//! A live session into the results: a control trial like any other (its IAE, solve times and tracking trajectory,
//! so that `moldy query iae` and the figures show it beside the simulated trials), the period-by-period timing
//! table `live`, and the whole session as an MCAP file that ROS 2 tools open.

use std::path::Path;

use moldy_links::{Arrays, MsgType};
use moldy_recordings::record::SessionWriter;

use super::session::LiveSession;
use crate::control::{iae, solve_stats, ClosedLoopResult, Trajectory, TrialStatus};
use crate::plant::Robot;
use crate::store::TrajectoryTable;

/// The session as a closed-loop result: measured states against the reference at every tick after the first,
/// the published commands, the solve times of the periods that solved.
pub fn closed_loop_result(session: &LiveSession, robot: &Robot, states: &[usize], lockstep: usize) -> ClosedLoopResult {
    let nx = robot.state_dim();
    let n = states.len();
    let periods = &session.periods;
    let mut traj = Trajectory {
        time: Vec::with_capacity(periods.len()),
        state: Vec::with_capacity(periods.len() * nx),
        reference: Vec::with_capacity(periods.len() * n),
        command: Vec::new(),
        solve_seconds: Vec::new(),
    };
    for (k, p) in periods.iter().enumerate() {
        traj.time.push(p.t);
        traj.state.extend_from_slice(&p.state);
        traj.reference.extend_from_slice(&p.reference);
        // Command row i is what was applied from tick i to tick i + 1.
        if k + 1 < periods.len() {
            traj.command.extend_from_slice(&p.command);
            traj.solve_seconds.push(if p.solve.is_finite() { p.solve } else { session.period });
        }
    }
    let after: Vec<f64> =
        traj.state.chunks_exact(nx).skip(1).flat_map(|row| states.iter().map(move |&i| row[i])).collect();
    let desired = traj.reference.get(n..).unwrap_or_default();
    let metrics = iae(&after, desired, n.max(1), session.period);
    let mut solve = solve_stats(&traj.solve_seconds, session.period);
    let solved = periods.len().saturating_sub(1);
    solve.within_period = if solved == 0 { 0.0 } else { (solved - session.misses.min(solved)) as f64 / solved as f64 };
    ClosedLoopResult {
        controller: session.controller.clone(),
        trial: 0,
        states: states.iter().map(|&i| robot.states[i].name.clone()).collect(),
        status: match &session.stopped {
            None => TrialStatus::Ok,
            Some((step, reason)) => TrialStatus::Failed { step: *step, reason: reason.to_string() },
        },
        iae: metrics,
        solve,
        lockstep,
        trajectory: traj,
    }
}

/// The timing of every period (the table `live` of the trial's job): tick, the state's age and stamp (relative to
/// the first tick), the publication's offset from its tick, latency, solve time and whether it was on time.
pub fn timing_table(session: &LiveSession, robot: &Robot) -> TrajectoryTable {
    let mut columns: Vec<String> =
        ["time", "stamp", "age", "published_after", "latency", "solve_seconds", "on_time"].map(String::from).to_vec();
    columns.extend(robot.state_names());
    columns.extend(robot.input_names());
    let mut data = Vec::with_capacity(session.periods.len() * columns.len());
    for p in &session.periods {
        let stamp = p.stamp - session.started_unix;
        data.extend(
            [p.t, stamp, p.age, p.published_after, p.latency, p.solve, f64::from(u8::from(p.on_time))]
                .map(|v| v as f32),
        );
        data.extend(p.state.iter().map(|&v| v as f32));
        data.extend(p.command.iter().map(|&v| v as f32));
    }
    TrajectoryTable { name: "live".into(), columns, data }
}

/// Writes the session to `path` as MCAP (ROS 2 CDR): `/moldy/state` (the state at each tick, stamped by the
/// robot), `/moldy/command`, `/moldy/reference` and `/moldy/timing` (`[solve, latency, age, on_time]`), all
/// `std_msgs/Float64MultiArray`, logged at the tick's Unix time.
pub fn write_mcap(session: &LiveSession, path: &Path) -> Result<u64, moldy_recordings::record::RecordError> {
    let mut w = SessionWriter::create(path)?;
    let state = w.add_topic("/moldy/state", MsgType::Float64MultiArray)?;
    let command = w.add_topic("/moldy/command", MsgType::Float64MultiArray)?;
    let reference = w.add_topic("/moldy/reference", MsgType::Float64MultiArray)?;
    let timing = w.add_topic("/moldy/timing", MsgType::Float64MultiArray)?;
    let ns = |unix: f64| (unix.max(0.0) * 1e9).round() as u64;
    let array = |data: &[f64]| Arrays { data: data.to_vec(), ..Arrays::default() };
    for p in &session.periods {
        let at = ns(session.started_unix + p.t);
        let stamp = if p.stamp.is_finite() { ns(p.stamp) } else { at };
        w.write(state, at, stamp, &array(&p.state))?;
        w.write(command, at, at, &array(&p.command))?;
        w.write(reference, at, at, &array(&p.reference))?;
        w.write(timing, at, at, &array(&[p.solve, p.latency, p.age, f64::from(u8::from(p.on_time))]))?;
    }
    Ok(w.finish()?.messages())
}
