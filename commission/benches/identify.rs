//! How long identification takes: a 60 s test (6000 samples) of the 40 ft
//! crane at 20 m, a PRBS then the free decay, through plant-sim's encoder.
//! Target (issue 31): under a second in release.
//!
//! `cargo bench -p rtg-commission --bench identify`

use std::time::Instant;

use commission::identify::{identify, Options, Trace};
use plant_sim::{PlantScenario, Simulation};
use rand::{Rng, SeedableRng};

#[path = "common/crane.rs"]
mod crane;

fn main() {
    let scenario = PlantScenario::from_toml_str(&crane::SCENARIO.replace("ROPE", "20.0"))
        .expect("the bench's scenario");
    let mut sim = Simulation::new(&scenario).expect("a native plant loads");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let n = 6000;
    let mut trace = Trace {
        sample_period_s: 0.01,
        twist_angle_rad: Vec::new(),
        couple_m: Vec::new(),
        commanded_m: Some(Vec::new()),
        rope_length_m: Vec::new(),
    };
    let mut u: f64 = 0.01;
    for k in 0..n {
        let s = *sim.sample();
        if k >= 5000 {
            u = 0.0;
        } else if k % 60 == 0 && rng.gen_bool(0.5) {
            u = -u;
        }
        trace.twist_angle_rad.push(s.twist_angle_rad);
        trace
            .couple_m
            .push(0.5 * (s.skew_positions_m[0] - s.skew_positions_m[1]));
        trace.commanded_m.as_mut().unwrap().push(u);
        trace.rope_length_m.push(s.rope_length_m);
        sim.advance_trolleys([u, -u])
            .expect("the bench's test runs");
    }
    let mut times = Vec::new();
    for _ in 0..5 {
        let started = Instant::now();
        let found = identify(&trace, &Options::default()).expect("the bench's test identifies");
        times.push(started.elapsed().as_secs_f64());
        std::hint::black_box(found);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "identification of a 60 s test (6000 samples): median {:.3} s, min {:.3} s, max {:.3} s of 5 (target < 1 s)",
        times[2], times[0], times[4]
    );
}
