//! `vouch montecarlo` as a script uses it: summary keys at the top level, plots, and resuming
//! without flying finished flights again.

use std::process::Command;

#[test]
fn montecarlo_writes_summary_and_resumes() {
    let out = std::env::temp_dir().join(format!("vouch-mc-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_vouch"))
            .args([
                "montecarlo",
                "--flights",
                "2",
                "--detectors",
                "mef",
                "--lighting",
                "noon",
                "--jobs",
                "2",
                "--out",
            ])
            .arg(&out)
            .output()
            .expect("run vouch")
    };
    let first = run();
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{err}");
    assert!(err.contains("0 already done, 2 to fly"), "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    for k in [
        "coverage_k2",
        "nees_mean",
        "coverage_k1",
        "coverage_k3",
        "nees_final_interval_95",
    ] {
        assert!(!s[k].is_null(), "summary.json lacks {k}: {s}");
    }
    let c2 = s["coverage_k2"].as_f64().expect("number");
    assert!((0.0..=1.0).contains(&c2));
    // the track's own ATE since the start, per group (a number, not a null)
    let ate = s["all_flights"]["ate_from_start_pct_median"]
        .as_f64()
        .expect("ate_from_start_pct_median");
    assert!(ate.is_finite() && ate > 0.0, "{ate}");
    assert!(out.join("drift_boxplot.png").exists() && out.join("uncertainty_growth.png").exists());
    // resume: nothing to fly; remove one flight and only that one is flown again
    let again = run();
    assert!(String::from_utf8_lossy(&again.stderr).contains("2 already done, 0 to fly"));
    let one = std::fs::read_dir(out.join("flights"))
        .expect("flights")
        .next()
        .expect("a flight")
        .expect("entry")
        .path();
    std::fs::remove_file(&one).expect("remove");
    let third = run();
    assert!(String::from_utf8_lossy(&third.stderr).contains("1 already done, 1 to fly"));
    // a corrupt flight file is an error that says what to do, not a panic
    std::fs::write(&one, b"{ not json").expect("write");
    let bad = run();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("delete it to fly again"));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn mixed_conditions_over_real_photos_are_drawn_per_flight_and_recorded() {
    let out = std::env::temp_dir().join(format!("vouch-mc-mixed-{}", std::process::id()));
    let tex = out.join("textures");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&tex).expect("dir");
    for f in ["0009_IMG_0455.jpg", "0089_IMG_0535.jpg"] {
        let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/real/seneca_swinglet/images")
            .join(f);
        std::fs::copy(&src, tex.join(f)).expect("copy a real photo");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "montecarlo",
            "--flights",
            "3",
            "--conditions",
            "mixed",
            "--textures",
        ])
        .arg(&tex)
        .args(["--jobs", "2", "--out"])
        .arg(&out)
        .output()
        .expect("run vouch");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(s["conditions"], "mixed");
    let f = s["failed_pairs_fraction"]
        .as_f64()
        .expect("failed_pairs_fraction");
    assert!((0.0..=1.0).contains(&f), "{f}");
    assert!(s["groups"]["mef/mixed"].is_object(), "{s}");
    // each flight records the photo it flew over and what it drew; the draws differ
    let mut draws = Vec::new();
    for e in std::fs::read_dir(out.join("flights")).expect("flights") {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(e.expect("entry").path()).expect("read"))
                .expect("json");
        let t = r["texture"].as_str().expect("texture");
        assert!(t.ends_with(".jpg"), "{t}");
        let m = &r["mixed"];
        let snr = m["snr_db"].as_f64().expect("snr");
        let blur = m["blur_px"].as_f64().expect("blur");
        assert!(
            (10.0..40.0).contains(&snr) && (0.0..2.0).contains(&blur),
            "{m}"
        );
        draws.push(snr);
    }
    assert_eq!(draws.len(), 3);
    assert!(draws.windows(2).all(|w| w[0] != w[1]), "{draws:?}");
    let _ = std::fs::remove_dir_all(&out);
}

fn vouch(args: &[&str], out: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(args)
        .arg(out)
        .output()
        .expect("run vouch")
}

#[test]
fn shards_merge_into_the_single_machine_summary() {
    let base = std::env::temp_dir().join(format!("vouch-mc-shards-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let run = ["montecarlo", "--flights", "3", "--jobs", "1", "--out"];
    let one = base.join("one");
    let o = vouch(&run, &one);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // two shards as separate processes, as a Slurm array or an Indexed Job runs them
    let (s0, s1) = (base.join("shard0"), base.join("shard1"));
    let mut procs = Vec::new();
    for (i, dir) in [(0, &s0), (1, &s1)] {
        let shard = format!("{i}/2");
        procs.push(
            Command::new(env!("CARGO_BIN_EXE_vouch"))
                .args([
                    "montecarlo",
                    "--flights",
                    "3",
                    "--jobs",
                    "1",
                    "--shard",
                    &shard,
                    "--out",
                ])
                .arg(dir)
                .spawn()
                .expect("spawn"),
        );
    }
    for mut p in procs {
        assert!(p.wait().expect("wait").success());
    }
    let count = |d: &std::path::Path| {
        std::fs::read_dir(d.join("flights"))
            .expect("flights")
            .count()
    };
    assert_eq!((count(&s0), count(&s1)), (2, 1), "flights 0 and 2, and 1");
    assert!(
        !s0.join("summary.json").exists(),
        "a shard writes no summary of its own"
    );
    // a merge of one shard alone says what is missing
    let merged = base.join("merged");
    let partial = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["montecarlo", "merge", "--out"])
        .arg(&merged)
        .arg(&s0)
        .output()
        .expect("merge");
    assert!(!partial.status.success());
    assert!(String::from_utf8_lossy(&partial.stderr).contains("has not finished"));
    let m = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["montecarlo", "merge", "--out"])
        .arg(&merged)
        .args([&s0, &s1])
        .output()
        .expect("merge");
    assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
    let a = std::fs::read(one.join("summary.json")).expect("single summary");
    let b = std::fs::read(merged.join("summary.json")).expect("merged summary");
    assert!(a == b, "the merged summary differs from the single run's");
    assert_eq!(count(&merged), 3);
    // a shard of another run is refused
    let other = base.join("other");
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "montecarlo",
            "--flights",
            "1",
            "--seed",
            "5",
            "--jobs",
            "1",
            "--shard",
            "0/2",
            "--out",
        ])
        .arg(&other)
        .output()
        .expect("run");
    assert!(o.status.success());
    let bad = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["montecarlo", "merge", "--out"])
        .arg(base.join("bad"))
        .args([&s0, &other])
        .output()
        .expect("merge");
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("another run"));
    let _ = std::fs::remove_dir_all(&base);
}

/// The shipped Slurm array script and Kubernetes Indexed Job, run as far as they go here: the
/// script under bash with the array variables Slurm sets, the Job's container command under sh
/// with the index Kubernetes sets (flights and volume path made small and local); the shards
/// then merge.
#[test]
fn the_cluster_job_definitions_run_their_shards() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let base = std::env::temp_dir().join(format!("vouch-mc-cluster-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).expect("dir");
    let bin_dir = std::path::Path::new(env!("CARGO_BIN_EXE_vouch"))
        .parent()
        .expect("bin dir")
        .to_path_buf();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let slurm = base.join("slurm");
    for i in 0..2 {
        let o = Command::new("bash")
            .arg(root.join("configs/cluster/montecarlo.sbatch"))
            .env("PATH", &path)
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("SLURM_ARRAY_TASK_COUNT", "2")
            .env("SLURM_CPUS_PER_TASK", "1")
            .env("VOUCH_MC_FLIGHTS", "2")
            .env("VOUCH_MC_OUT", &slurm)
            .output()
            .expect("bash");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    assert!(slurm.join("shard-0/run.json").exists() && slurm.join("shard-1/run.json").exists());
    // the Job: its container command, at each completion index
    let text =
        std::fs::read_to_string(root.join("configs/cluster/montecarlo-job.yaml")).expect("yaml");
    let docs = yaml_rust2::YamlLoader::load_from_str(&text).expect("valid YAML");
    let job = &docs[0];
    assert_eq!(job["kind"].as_str(), Some("Job"));
    assert_eq!(job["spec"]["completionMode"].as_str(), Some("Indexed"));
    let n = job["spec"]["completions"].as_i64().expect("completions");
    let c = &job["spec"]["template"]["spec"]["containers"][0]["command"];
    assert_eq!(c[0].as_str(), Some("sh"));
    let cmd = c[2].as_str().expect("command");
    assert!(
        cmd.contains(&format!("/{n}\"")),
        "the shard count in {cmd:?} is not completions = {n}"
    );
    let k8s = base.join("k8s");
    let small = cmd
        .replace("--flights 420", "--flights 1")
        .replace("--jobs 2", "--jobs 1")
        .replace("/results", &k8s.display().to_string());
    for i in 0..n {
        let o = Command::new("sh")
            .args(["-c", &small])
            .env("PATH", &path)
            .env("JOB_COMPLETION_INDEX", i.to_string())
            .output()
            .expect("sh");
        assert!(
            o.status.success(),
            "index {i}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    for (shards, total) in [(slurm, 2), (k8s, 1)] {
        let dirs: Vec<_> = std::fs::read_dir(&shards)
            .expect("shards")
            .map(|e| e.expect("entry").path())
            .collect();
        let m = Command::new(env!("CARGO_BIN_EXE_vouch"))
            .args(["montecarlo", "merge", "--out"])
            .arg(shards.join("merged"))
            .args(&dirs)
            .output()
            .expect("merge");
        assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
        let s: serde_json::Value = serde_json::from_slice(
            &std::fs::read(shards.join("merged/summary.json")).expect("summary"),
        )
        .expect("json");
        assert_eq!(s["flights_total"].as_u64(), Some(total));
    }
    let _ = std::fs::remove_dir_all(&base);
}
