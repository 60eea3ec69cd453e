//! `vouch sensitivity`: ranked contributions and the what-if table behave as a measurement model
//! must: halving a source never raises the final uncertainty, and halving the dominant one
//! (the focal length, whose error is shared by every epoch) lowers it.

use std::process::Command;

#[test]
fn halving_sources_never_raises_the_final_uncertainty() {
    let out = std::env::temp_dir().join(format!("vouch-sens-{}", std::process::id()));
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["sensitivity", "--out"])
        .arg(&out)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sensitivity.json")).expect("json"))
            .expect("parse");
    let u0 = j["final_U_m"].as_f64().expect("U");
    let shares: f64 = j["contributions"]
        .as_array()
        .expect("list")
        .iter()
        .map(|c| c["share_pct"].as_f64().unwrap_or(0.0))
        .sum();
    assert!((shares - 100.0).abs() < 1e-6, "shares sum to {shares}");
    for w in j["what_if_halved"].as_array().expect("list") {
        let ch = w["change_pct"].as_f64().expect("change");
        // a halved source can only shrink the stated U (tiny noise from a different flight aside)
        assert!(ch <= 0.5, "{}: {ch:+.2} %", w["source"]);
        if w["source"] == "u_focal_rel" {
            assert!(
                ch < -10.0,
                "halving u_c should matter: {ch:+.2} % of {u0} m"
            );
        }
    }
    assert!(out.join("sensitivity.png").exists());
    let _ = std::fs::remove_dir_all(&out);
}
