//! What an FMU plant costs (issue 32): the project's own crane exported as
//! an FMU (rtg-plant-sim export-fmu: crane-fmu's cdylib, the same twist and
//! RK4 as the native plant) and run back as plant-sim's plant, so that the
//! two plants integrate the same equations and only the FMI boundary
//! differs.
//!
//! 1. one fmi2DoStep of a 1 ms communication step (one RK4 step), through
//!    rtg-fmi's instance, against the native plant's physics step;
//! 2. one sample period of plant-sim's `Simulation` (10 physics steps) on
//!    the FMU plant against the native plant, in one run (a ratio);
//! 3. the lockstep loop (plant-sim serve + rtg-controller over Zenoh, LQR
//!    on paper-digital, 4500 steps) on the FMU plant against the native
//!    plant, runs alternating, steps per second as medians and their ratio.
//!
//! `cargo bench -p rtg-tests --bench fmu`

use std::path::PathBuf;
use std::time::{Duration, Instant};

use controller::LawName;
use lab::distributed::{self, Launcher, LoopSpec};
use plant_sim::{PlantScenario, Simulation};

fn repository() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Nanoseconds per period of `sim`, `periods` periods, LQR-like input.
fn period_ns(sim: &mut Simulation, periods: u32) -> f64 {
    let start = Instant::now();
    for k in 0..periods {
        let u = 0.2 * (f64::from(k) * 0.01).sin();
        sim.advance(u).expect("the plant steps");
    }
    start.elapsed().as_nanos() as f64 / f64::from(periods)
}

fn main() -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("rtg-bench-fmu-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let native_text = std::fs::read_to_string(repository().join("scenarios/paper-digital.toml"))?;
    let fmu_text = rtg_tests::fmu::on_exported_crane(&dir, &native_text)?;
    let native = PlantScenario::from_toml_str(&native_text)?;
    let on_fmu = PlantScenario::from_toml_str(&fmu_text)?;

    // 1 and 2: the plant alone, alternating, 7 rounds of 4500 periods.
    let (mut native_ns, mut fmu_ns) = (Vec::new(), Vec::new());
    let mut step_p50 = Vec::new();
    for _ in 0..7 {
        native_ns.push(period_ns(&mut Simulation::new(&native)?, 4500));
        let mut sim = Simulation::new(&on_fmu)?;
        fmu_ns.push(period_ns(&mut sim, 4500));
        step_p50.push(
            sim.fmu_step_times()
                .expect("an FMU plant")
                .value_at_quantile(0.5) as f64,
        );
    }
    let (n, f) = (median(native_ns), median(fmu_ns));
    println!(
        "one sample period (10 physics steps), medians of 7 x 4500: native {n:.0} ns, FMU plant \
         {f:.0} ns (x{:.2}); one fmi2DoStep of 1 ms (one RK4 step), p50 {:.0} ns",
        f / n,
        median(step_p50)
    );

    // 3: the lockstep loop, alternating native and FMU, 3 runs each.
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let launcher = Launcher {
        plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo, vec!["controller".into()]),
    };
    let fmu_file = dir.join("paper-digital-on-fmu.toml");
    std::fs::write(&fmu_file, &fmu_text)?;
    let (mut native_rates, mut fmu_rates) = (Vec::new(), Vec::new());
    for i in 0..6 {
        let (file, rates) = if i % 2 == 0 {
            (
                repository().join("scenarios/paper-digital.toml"),
                &mut native_rates,
            )
        } else {
            (fmu_file.clone(), &mut fmu_rates)
        };
        let spec = LoopSpec::lockstep(file, LawName::Lqr, vec![1], dir.join(format!("run-{i}")));
        let outcome = distributed::run_lockstep(&launcher, &spec, Duration::from_secs(300))?;
        let plant = &outcome.plants[0];
        anyhow::ensure!(plant.deterministic, "run {i} missed deadlines: {plant:?}");
        rates.push((plant.samples - 1) as f64 / plant.loop_wall_s);
    }
    let (n, f) = (median(native_rates.clone()), median(fmu_rates.clone()));
    println!(
        "lockstep loop, LQR on paper-digital, 4500 steps: native {n:.0} steps/s, FMU plant {f:.0} \
         steps/s (medians of 3 alternating runs; ratio {:.3}); runs {native_rates:.0?} / {fmu_rates:.0?}",
        f / n
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
