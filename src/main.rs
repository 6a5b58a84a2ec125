//! The `moldy` command: parse → load and check the spec → plan → run → report.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

use moldy::cli::doctor::DoctorReport;
use moldy::cli::{load_spec, report_error, Cli, Command, StudyArgs};
use moldy::pipeline::{self, Plan};

fn main() -> ExitCode {
    moldy::util::allocator::keep_freed_memory();
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(err) => ExitCode::from(report_error(err.as_ref())),
    }
}

/// Runs the command; the exit status when it did not fail.
fn run(cli: Cli) -> Result<u8> {
    // A cap that names no level would silently run the portable paths: refuse it before anything runs.
    moldy::kernels::isa::cap_from_env().map_err(moldy::Error::from)?;
    match cli.command {
        Command::Worker(args) => {
            pipeline::catch_interrupts()?;
            if args.probe {
                pipeline::answer_probe(&args.dir)?;
            } else {
                pipeline::run_worker(&args.dir)?;
            }
        }
        Command::Init(args) => print!("{}", moldy::cli::init(&args)?),
        Command::Run(StudyArgs { run: mut args, force, executor, dry_run }) => {
            if let Some(kind) = executor {
                // Another kind than the file's replaces its section (those options belong to the other kind), and
                // comes before the `--set`s, which may then set this kind's options; the same kind keeps it.
                let file =
                    moldy::cli::load_spec(&moldy::cli::SpecArgs { spec: args.spec.spec.clone(), set: Vec::new() });
                let current = match file.map(|(_, s)| s.resources.executor) {
                    Ok(moldy::spec::ExecutorSpec::Slurm(_)) => "slurm",
                    _ => "local",
                };
                if kind != current {
                    args.spec.set.insert(0, format!("resources.executor={{kind: {kind}}}"));
                }
            }
            let (source, spec) = load_spec(&args.spec)?;
            pipeline::check_inputs(&source, &spec)?;
            let plan = Plan::new(spec, &source, args.device, args.results.results)?
                .with_database(args.results.db)
                .forcing(&force);
            if dry_run {
                pipeline::check_executor(&plan.spec)?;
                print!("{}", pipeline::dry_run(&plan)?);
                return Ok(0);
            }
            pipeline::catch_interrupts()?;
            let report = pipeline::run(&plan)?;
            print!("{}", report.render());
            return Ok(report.exit_code());
        }
        Command::Validate(args) => {
            let (source, spec) = load_spec(&args)?;
            pipeline::check_inputs(&source, &spec)?;
            println!("{}: ok (experiment `{}`)", args.spec.display(), spec.name);
            if let Some(why) = spec.plant.no_simulator() {
                println!("the control stage will be skipped: {why}");
            }
        }
        Command::Data(args) => {
            refuse_db(&args.results, "data")?;
            let (source, spec) = load_spec(&args.spec)?;
            pipeline::check_results_dir(&args.results.results)?;
            let spec_dir = source.file().parent().unwrap_or(std::path::Path::new("."));
            let prepared = moldy::data::prepare(&spec, spec_dir, &args.results.results).map_err(moldy::Error::from)?;
            print!("{}", prepared.summary(&spec.plant.robot()));
        }
        Command::Train(args) => {
            refuse_db(&args.results, "train")?;
            let (source, spec) = load_spec(&args.spec)?;
            let plan = Plan::new(spec, &source, args.device, args.results.results)?;
            pipeline::check_results_dir(&plan.results_dir)?;
            tch::set_num_threads(plan.threads as i32 * plan.workers as i32);
            let (spec, train) = (&plan.spec, &plan.spec.train);
            // Bad input (the data, the models to start from) is refused before anything is written.
            let pending = moldy::data::prepare_dataset(spec, &plan.spec_dir, &plan.results_dir, false)
                .map_err(moldy::Error::from)?;
            let start = pipeline::check_start_from(train, &plan.spec_dir, &plan.database, &pending.dataset().meta)?;
            let prepared = pending.save().map_err(moldy::Error::from)?;
            let mut report = pipeline::train_configuration(
                spec,
                &prepared,
                train,
                &plan.results_dir,
                &start,
                plan.device,
                &mut |_| Vec::new(),
            )?;
            report.validate(spec, &prepared.dataset, plan.device)?;
            print!("{}", report.render());
        }
        Command::Control(args) => print!("{}", moldy::cli::control(&args)?),
        Command::Simulate(args) => println!("{}", moldy::cli::simulate(&args)?),
        Command::Schedule(args) => println!("{}", moldy::cli::schedule(&args)?),
        Command::Live(args) => {
            pipeline::catch_interrupts()?;
            let (text, failed) = moldy::cli::live(&args)?;
            print!("{text}");
            if failed {
                return Ok(1);
            }
        }
        Command::Emulate(args) => {
            pipeline::catch_interrupts()?;
            println!("{}", moldy::cli::emulate(&args)?);
        }
        Command::Bench(args) => print!("{}", moldy::bench::run(&args.which, args.quick, args.seconds)?),
        Command::Query(args) => print!("{}", moldy::cli::query(&args)?),
        Command::Status(args) => print!("{}", moldy::cli::status(&args)?),
        Command::Figures(args) => print!("{}", moldy::cli::figures(&args)?),
        Command::Serve(args) => moldy::cli::serve(&args)?,
        Command::Doctor => print!("{}", DoctorReport::collect().render()),
        Command::Schema => print!("{}", moldy::spec::experiment_schema()),
    }
    Ok(0)
}

/// `--db` on a subcommand that writes no database would be silently ignored: refuse it.
fn refuse_db(results: &moldy::cli::ResultsArgs, command: &'static str) -> Result<()> {
    match &results.db {
        Some(db) => Err(moldy::Error::from(moldy::UsageError::NoDatabase { command, db: db.clone() }).into()),
        None => Ok(()),
    }
}
