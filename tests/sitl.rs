//! Lock-step software-in-the-loop flights (simulated clock, no sleeps): determinism, the thesis
//! anchors, and whether the stated uncertainty is honest over seeds.

use vouch::cli::sim::{settings, SimArgs};
use vouch::eval::record::trajectory_csv;
use vouch::sitl::{run, summarize, SimSettings, Summary};

fn args(mission: &str, seed: u64) -> SimArgs {
    SimArgs::with_defaults(mission, seed, std::env::temp_dir())
}

fn fly(s: &SimSettings) -> (Summary, String) {
    let out = run(s, &mut |_, _| {}).expect("flight");
    (summarize(&out), trajectory_csv(&out.epochs).expect("csv"))
}

#[test]
fn same_seed_gives_byte_identical_csv() {
    let s = settings(&args("delivery", 3)).expect("settings");
    let (a, csv_a) = fly(&s);
    let (_, csv_b) = fly(&s);
    assert_eq!(csv_a, csv_b);
    assert!(
        a.track.frames > 40,
        "delivery should give ~48 VO frames, got {}",
        a.track.frames
    );
    let other = settings(&args("delivery", 4)).expect("settings");
    assert_ne!(fly(&other).1, csv_a, "another seed must differ");
}

#[test]
fn delivery_length_error_within_1_percent() {
    // protocol: the camera's calibration is exact (no drawn focal error: a 1 % focal error is a
    // 1 % scale error whatever the VO does); IMU, altimeter, gusts and start error as stated.
    let mut a = args("delivery", 1);
    a.exact_calibration = true;
    let (s, _) = fly(&settings(&a).expect("settings"));
    println!("delivery: {s:?}");
    assert!(
        (s.track.distance_m - 60.0).abs() < 2.0,
        "distance {}",
        s.track.distance_m
    );
    assert!(
        s.track.length_error_pct.abs() <= 1.0,
        "length error {:.3} %",
        s.track.length_error_pct
    );
    assert_eq!(s.failed_pairs, 0);
    assert_eq!(s.accepted_by_ekf, 1.0);
    // clean frames at noon: every pair's motion prior is corrected from the images (the
    // chain's first frame has none)
    let p = s.prior_phase;
    assert_eq!(
        (p.corrected, p.refused),
        (s.track.frames as u64 - 1, 0),
        "{p:?} for {} frames",
        s.track.frames
    );
}

#[test]
fn square_max_error_within_half_a_metre() {
    let mut a = args("square", 1);
    a.exact_calibration = true;
    let (s, _) = fly(&settings(&a).expect("settings"));
    println!("square: {s:?}");
    assert!(
        s.track.distance_m > 150.0,
        "distance {}",
        s.track.distance_m
    );
    assert!(
        s.track.max_error_m <= 0.5,
        "max error {:.3} m",
        s.track.max_error_m
    );
}

#[test]
fn k2_coverage_over_20_seeds_between_090_and_099() {
    let (mut c1, mut c2, mut c3, mut nees) = (0.0, 0.0, 0.0, 0.0);
    let n = 20;
    for seed in 0..n {
        let (s, _) = fly(&settings(&args("delivery", 100 + seed)).expect("settings"));
        println!(
            "seed {:3}: final err {:.3} m, σ {:.3}/{:.3}, k2 {:.3}, NEES {:.2}",
            100 + seed,
            s.track.final_error_m,
            s.track.final_sigma_n_m,
            s.track.final_sigma_e_m,
            s.track.coverage_k2,
            s.track.nees_mean
        );
        c1 += s.track.coverage_k1;
        c2 += s.track.coverage_k2;
        c3 += s.track.coverage_k3;
        nees += s.track.nees_mean;
    }
    let nf = n as f64;
    println!(
        "over {n} seeds: coverage k1 {:.3} k2 {:.3} k3 {:.3}, NEES {:.2}",
        c1 / nf,
        c2 / nf,
        c3 / nf,
        nees / nf
    );
    assert!(
        (0.90..=0.99).contains(&(c2 / nf)),
        "k = 2 coverage {:.3}",
        c2 / nf
    );
}

/// A link that drops out states what it hides. The square mission with the autopilot's stream
/// cut for 450 ms every 3 s: frames in an outage get an attitude held up to 450 ms old, the
/// frames after it one interpolated across the gap, some of them in the square's turns. The
/// estimate is what it is (the same with or without the held values' variance); stated with
/// it, seeds 1 and 2 cover their errors (k2 0.998 and 1.0; without it 0.61 and 0.74, NEES 13.4
/// and 8.8).
#[test]
fn a_link_outage_is_stated_not_hidden() {
    for seed in [1, 2] {
        let mut a = args("square", seed);
        a.link_outage_ms = 450.0;
        a.link_outage_every_s = 3.0;
        let (s, _) = fly(&settings(&a).expect("settings"));
        println!(
            "seed {seed}: RMSE {:.3} m, k2 {:.3}, NEES {:.2}",
            s.track.rmse_m, s.track.coverage_k2, s.track.nees_mean
        );
        assert!(s.track.frames > 200, "frames {}", s.track.frames);
        assert!(
            s.track.coverage_k2 >= 0.9 && s.track.nees_mean <= 3.0,
            "seed {seed}: k2 {:.3}, NEES {:.2}",
            s.track.coverage_k2,
            s.track.nees_mean
        );
    }
}

/// The outage flags are checked: one as long as its period, or with the direct sensor path
/// (no MAVLink stream to cut), is refused.
#[test]
fn link_outage_flags_are_checked() {
    let mut a = args("square", 1);
    a.link_outage_ms = 3000.0;
    a.link_outage_every_s = 3.0;
    assert!(settings(&a).is_err());
    a.link_outage_ms = 300.0;
    a.direct = true;
    assert!(settings(&a).is_err());
    a.direct = false;
    assert!(settings(&a).is_ok());
}
