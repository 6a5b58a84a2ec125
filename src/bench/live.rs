//! The `live` rows: NEMPC against the emulated grub over UDP on loopback, in real time.

use crate::plant::{Grub, Plant};

use super::fixtures::bench_grub_model;
use super::table::{ms, Measurement};

/// Live NEMPC against the emulated grub over UDP on loopback, in real time, with a 12 → 1024 → 8 model: at 25 Hz
/// with the paper's hardware settings (P = 1000, 300 parents, 100 strangers, tournament 5, H = 30) and at 100 Hz
/// with the simulation settings. Latency runs from a state's arrival to the command planned from it being
/// published (about a period: the loop compensates the delay), jitter is the spread of the publications' offsets
/// from their ticks, and a miss is a solve that did not finish within its period.
pub(super) fn live(seconds: f64) -> Result<Vec<Measurement>, crate::Error> {
    use crate::live::{jitter, planner_controller, run_emulator, run_session, LiveTask, Spread};
    use crate::spec::{EmulatorSpec, LiveSpec, NempcSpec, Selection, TournamentSelection};
    use moldy_links::udp::{UdpController, UdpRobot};
    let plant = Grub::default();
    let robot = crate::plant::Robot::of(&plant);
    let hardware = NempcSpec {
        population: 1000,
        parents: 300,
        strangers: 100,
        selection: Selection::Tournament(TournamentSelection { size: 5 }),
        horizon: 30,
        ..NempcSpec::default()
    };
    let cases = [("25 Hz (P 1000, H 30)", 25.0, hardware), ("100 Hz (sim settings)", 100.0, NempcSpec::default())];
    let mut rows = Vec::new();
    for (name, rate, nempc) in cases {
        let control =
            crate::spec::ControlSpec { rate, duration: seconds, command_filter: 0.1, nempc, ..Default::default() };
        let states = control.state_indices(&robot).expect("grub angles");
        let reference = crate::control::Reference::new(&control.reference, &robot, &states, std::path::Path::new("."))
            .map_err(crate::pipeline::PipelineError::ControlSetup)?;
        let live = LiveSpec { hold_start: 0.5, hold_end: 0.2, safe_command: vec![100.0; 4], ..LiveSpec::default() };
        let unreachable = |e: moldy_links::LinkError| crate::Error::from(crate::live::LiveError::Link(e));
        let mut link = UdpController::bind("127.0.0.1:0".parse().expect("address"), None, 8).map_err(unreachable)?;
        let mut robot_link =
            UdpRobot::bind("127.0.0.1:0".parse().expect("address"), link.local_addr(), 4).map_err(unreachable)?;
        let emulator = EmulatorSpec { duration: seconds + 15.0, ..EmulatorSpec::default() };
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop = done.clone();
        let x0 = plant.default_state();
        let handle = std::thread::spawn(move || {
            let plant = Grub::default();
            let stop = || stop.load(std::sync::atomic::Ordering::SeqCst);
            run_emulator(&plant, &emulator, &mut robot_link, &x0, &[100.0; 4], 1, &stop)
        });
        let factory = planner_controller(bench_grub_model(1), control.clone(), robot.bounds.clone(), states, 7, true);
        let task =
            LiveTask { robot: &robot, control: &control, live: &live, reference: &reference, steps: control.steps() };
        let session = run_session(&task, &mut link, factory, &|| false, &|_| {});
        done.store(true, std::sync::atomic::Ordering::SeqCst);
        let _ = handle.join();
        let session = session?;
        let periods = session.periods.len().saturating_sub(1);
        let latency = Spread::of(session.periods.iter().map(|p| p.latency));
        let solve = Spread::of(session.periods.iter().map(|p| p.solve));
        let stopped =
            session.stopped.as_ref().map(|(k, r)| format!("; STOPPED at period {k}: {r}")).unwrap_or_default();
        rows.push(Measurement {
            name: format!("live {name}: latency"),
            median_s: latency.p50,
            min_s: latency.min,
            runs: latency.count,
            note: format!(
                "p99 {}, max {}; publish jitter {:.3} ms; {} misses of {periods} periods over {:.0} s{stopped}",
                ms(latency.p99, 2),
                ms(latency.max, 2),
                jitter(&session) * 1e3,
                session.misses,
                periods as f64 / rate
            ),
        });
        rows.push(Measurement {
            name: format!("live {name}: solve"),
            median_s: solve.p50,
            min_s: solve.min,
            runs: solve.count,
            // Late solves are dropped unmeasured (the loop publishes the plan instead), so none on time is none.
            note: if solve.count == 0 {
                format!("no solve finished within its period of {:.1} ms", 1e3 / rate)
            } else {
                format!("p99 {:.2} ms, max {:.2} ms, period {:.1} ms", solve.p99 * 1e3, solve.max * 1e3, 1e3 / rate)
            },
        });
    }
    Ok(rows)
}
