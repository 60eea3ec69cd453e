//! The checks: pure functions from what was heard ([`Observations`]) and vouch's side of the
//! setup ([`VouchSide`]) to the problems, each with the value found, the value wanted and why,
//! for the firmware found. The wanted values come from [`super::wanted`].

use super::observe::{Autopilot, Observations, VersionSource, DOWN};
use super::wanted::{self, Wanted, DEFAULT_LATENCY_MS};
use super::{param_f64, Found, Problem, Severity, Vehicle};
use crate::config::PoseOutput;
use crate::mavlink::firmware::{CovarianceMode, Family, Firmware, IngestRule, Version};

/// vouch's capture → ODOMETRY-written latency, and where the number came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Latency {
    pub ms: f64,
    pub source: String,
}

impl Default for Latency {
    fn default() -> Self {
        Self {
            ms: DEFAULT_LATENCY_MS,
            source: format!(
                "the default {DEFAULT_LATENCY_MS} ms, measured in SITL (p50 9.4 ms, p99 14.8 ms): \
                 give --latency-ms or --summary for this vehicle's"
            ),
        }
    }
}

/// vouch's side of the setup: its configuration, its latency, the link.
#[derive(Clone, Debug, PartialEq)]
pub struct VouchSide {
    /// What the link or the log is ("udpin:0.0.0.0:14550", a file name), for the messages.
    pub source: String,
    pub live: bool,
    /// `companion.output`.
    pub output: PoseOutput,
    /// `companion.ekf_covariance` (auto when not configured).
    pub covariance: CovarianceMode,
    /// `companion.origin` = [lat °, lon °, alt m], if configured.
    pub origin: Option<[f64; 3]>,
    pub latency: Latency,
    /// The baud rate when vouch's link to the autopilot is a serial port.
    pub serial_baud: Option<u32>,
    /// vouch signs its frames (`companion.signing_key`): 13 more bytes per frame.
    pub signed: bool,
    /// `companion.rangefinder_component_id`: another component whose DISTANCE_SENSOR vouch takes.
    pub rangefinder_component: Option<u8>,
    /// `companion.rangefinder`: vouch reads its own rangefinder ("can:IFACE"), "" for none.
    pub own_rangefinder: String,
}

impl Default for VouchSide {
    fn default() -> Self {
        Self {
            source: String::new(),
            live: false,
            output: PoseOutput::Odometry,
            covariance: CovarianceMode::Auto,
            origin: None,
            latency: Latency::default(),
            serial_baud: None,
            signed: false,
            rangefinder_component: None,
            own_rangefinder: String::new(),
        }
    }
}

/// ATTITUDE slower than this is a warning, Hz (vouch interpolates attitude at the frame time).
pub const ATTITUDE_MIN_HZ: f64 = 20.0;
/// A measured rate within this fraction below a setting counts as that setting (schedulers do
/// not hit rates exactly; 5245 ATTITUDE in 263.4 s is 19.9 Hz at a 20 Hz setting).
pub const RATE_TOLERANCE: f64 = 0.1;
/// VISO_DELAY_MS / EKF2_EV_DELAY within this of the wanted value is fine, ms.
pub const DELAY_TOLERANCE_MS: f64 = 5.0;
/// VISO_QUAL_MIN / EKF2_EV_QMIN above this drops poses vouch's σ already accounts for.
pub const QUALITY_MIN_SANE: f32 = 20.0;
/// EKF3 drops external-navigation samples closer than 20 ms (extNavIntervalMin_ms), Hz.
pub const EKF3_MAX_EXTNAV_HZ: f64 = 50.0;
/// MAVLink 2 header (10) and checksum (2) bytes, and the signature's 13.
pub const MAVLINK2_OVERHEAD_BYTES: u32 = 12;
pub const MAVLINK2_SIGNATURE_BYTES: u32 = 13;

/// The serial time of the bytes of an ODOMETRY frame ArduPilot does not subtract (header,
/// checksum, signature: it takes off the payload's own time at the port's baud), ms; 0 off
/// serial (UDP, TCP).
pub fn unsubtracted_header_ms(baud: Option<u32>, signed: bool) -> f64 {
    match baud {
        Some(b) if b > 0 => {
            let bytes = MAVLINK2_OVERHEAD_BYTES + if signed { MAVLINK2_SIGNATURE_BYTES } else { 0 };
            // 8N1: 10 bits per byte
            f64::from(bytes * 10) / f64::from(b) * 1e3
        }
        _ => 0.0,
    }
}

/// VISO_DELAY_MS for vouch: its latency plus the unsubtracted header time, whole ms, 0..250.
pub fn wanted_viso_delay_ms(latency_ms: f64, baud: Option<u32>, signed: bool) -> f64 {
    (latency_ms + unsubtracted_header_ms(baud, signed))
        .round()
        .clamp(0.0, 250.0)
}

/// Everything the checks share.
struct Ctx<'a> {
    obs: &'a Observations,
    vs: &'a VouchSide,
    ap: Autopilot,
    version: Option<Version>,
    /// The autopilot sent its whole parameter list.
    complete: bool,
    /// It sent parameters at all.
    any_params: bool,
    problems: Vec<Problem>,
    /// Checks not run for want of their parameter.
    skipped: Vec<String>,
}

impl Ctx<'_> {
    fn p(&self, name: &str) -> Option<f32> {
        self.obs.param(name)
    }

    fn entry(&self, name: &str) -> Option<&'static Wanted> {
        wanted::lookup(self.ap.family, self.ap.vehicle, self.version, name)
    }

    fn push(&mut self, p: Problem) {
        self.problems.push(p);
    }

    /// The value of `name`, or `None` (recorded as skipped, or a problem when a core parameter
    /// is absent from a complete list).
    fn value(&mut self, name: &str) -> Option<f32> {
        if let Some(v) = self.p(name) {
            return Some(v);
        }
        let e = self.entry(name);
        if let Some(e) = e.filter(|e| e.core && self.complete) {
            let n = self
                .obs
                .autopilot_sender()
                .and_then(|s| s.param_count)
                .unwrap_or(0);
            self.push(Problem::param(
                name,
                Found::Missing,
                e.wanted_text(),
                format!(
                    "not in the autopilot's complete parameter list ({n} parameters): this \
                     firmware was built without it; {}",
                    e.why
                ),
                e.severity,
            ));
        } else if !self.skipped.iter().any(|s| s == name) {
            self.skipped.push(name.to_string());
        }
        None
    }

    /// A table entry judged by its [`Accept`] rule.
    fn table(&mut self, name: &str) {
        let Some(e) = self.entry(name) else {
            return;
        };
        let Some(v) = self.value(name) else {
            return;
        };
        if e.accepts(v) {
            return;
        }
        self.push(Problem::param(
            name,
            Found::param(v),
            e.wanted_text(),
            explain(e, v),
            e.severity,
        ));
    }
}

/// "{what the found value means}; {why}".
fn explain(e: &Wanted, v: f32) -> String {
    match e.meaning(v) {
        Some(m) => format!("{m}; {}", e.why),
        None => e.why.to_string(),
    }
}

/// The median of `v` (sorted in place); `None` when empty.
fn median(v: &mut [f64]) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// The problems of the autopilot's setup for vouch's poses, errors first.
pub fn check(obs: &Observations, vs: &VouchSide) -> Vec<Problem> {
    let Some(ap) = obs.autopilot() else {
        let heard = obs.others();
        let who = if heard.is_empty() {
            "nothing sent a HEARTBEAT".to_string()
        } else {
            let list: Vec<String> = heard
                .iter()
                .map(|((s, c), _, t)| format!("{s}/{c} {}", super::mav_type_name(*t)))
                .collect();
            format!("only {} sent one", list.join(", "))
        };
        return vec![Problem::stream(
            "HEARTBEAT",
            Found::Missing,
            "an autopilot's HEARTBEAT",
            format!(
                "no HEARTBEAT from an autopilot on {} ({who}): check the cable or address, the \
                 baud rate, and that the autopilot's port speaks MAVLink (SERIALn_PROTOCOL 2)",
                vs.source
            ),
            Severity::Error,
        )];
    };
    let sender = obs.autopilot_sender();
    let mut c = Ctx {
        obs,
        vs,
        ap,
        version: obs.version().map(|(v, _)| v),
        complete: sender.is_some_and(|s| s.params_complete()),
        any_params: sender.is_some_and(|s| !s.params.is_empty()),
        problems: Vec::new(),
        skipped: Vec::new(),
    };
    version_checks(&mut c);
    match ap.family {
        Family::ArduPilot => ardupilot(&mut c),
        Family::Px4 => px4(&mut c),
        other => {
            let n = match other {
                Family::Other(n) => n.to_string(),
                _ => "0 (generic)".into(),
            };
            c.push(Problem::stream(
                "HEARTBEAT",
                Found::Text(format!("MAV_AUTOPILOT {n}")),
                "ArduPilot (3) or PX4 (12)",
                "the doctor knows the parameters of ArduPilot and PX4 only: the parameter \
                 checks were skipped; the stream checks still apply",
                Severity::Warning,
            ));
        }
    }
    rangefinder(&mut c);
    attitude_stream(&mut c);
    origin(&mut c);
    vouch_poses(&mut c);
    params_summary(&mut c);
    let mut p = c.problems;
    p.sort_by_key(|p| p.severity);
    p
}

fn version_checks(c: &mut Ctx) {
    let fw = Firmware {
        family: c.ap.family,
        version: c.version,
    };
    if !matches!(c.ap.family, Family::ArduPilot | Family::Px4) {
        return;
    }
    let Some((v, _)) = c.obs.version() else {
        c.push(Problem::stream(
            "AUTOPILOT_VERSION",
            Found::Missing,
            "the firmware version",
            "no AUTOPILOT_VERSION and no version banner: the version-specific checks (names \
             that changed, the covariance rule) go by which parameters exist; on a live link \
             vouch asks with MAV_CMD_REQUEST_MESSAGE 148",
            Severity::Info,
        ));
        return;
    };
    if c.ap.family != Family::ArduPilot {
        c.push(Problem::stream(
            "ODOMETRY",
            Found::Text(format!("PX4 {v}")),
            "the per-axis variance (as stated)",
            "PX4 takes the covariance's per-axis variances c0, c6, c11 (floored by \
             EKF2_EVP_NOISE²) when estimator_type is not NAIVE: vouch sends VIO (3) and its \
             covariance as stated (companion.ekf_covariance = auto)",
            Severity::Info,
        ));
        return;
    }
    if v < (Version {
        major: 4,
        minor: 2,
        patch: 0,
        kind: 0,
    }) && c.vs.output == PoseOutput::Odometry
    {
        c.push(Problem::stream(
            "ODOMETRY",
            Found::Text(format!("ArduPilot {v}")),
            "4.2 or later",
            "ArduPilot handles ODOMETRY from 4.2 (PR #19563, Dec 2021); whether this build \
             does is UNVERIFIED: update the firmware, or send VISION_POSITION_ESTIMATE \
             (companion.output = \"vision_position_estimate\"), which VISO_TYPE 1 takes",
            Severity::Warning,
        ));
    }
    let rule = IngestRule::of(&fw);
    let (formula, rule_text, sure) = match rule {
        IngestRule::CbrtSumSquares if v.at_least(4, 7) => (
            "∛(c0² + c6² + c11²)",
            "posErr = ∛(c0² + c6² + c11²) assumed: whether 4.7 has PR #32084 (√(c0 + c6 + \
             c11)) is UNVERIFIED",
            false,
        ),
        IngestRule::CbrtSumSquares => (
            "∛(c0² + c6² + c11²)",
            "posErr = ∛(c0² + c6² + c11²) (4.1 – 4.6, from PR #14516)",
            true,
        ),
        _ => (
            "√(c0 + c6 + c11)",
            "posErr = √(c0 + c6 + c11) (PR #32084, from 4.8)",
            true,
        ),
    };
    let used = c.vs.covariance.rule(&fw);
    let (severity, why) = if used != rule {
        (
            Severity::Warning,
            format!(
                "GCS_MAVLINK::handle_odometry of ArduPilot {v}: {rule_text}; \
                 companion.ekf_covariance prepares the covariance for {}, so EKF3 gets another \
                 σ than vouch states: set companion.ekf_covariance = \"auto\"",
                rule_name(used)
            ),
        )
    } else {
        let extra = if sure {
            ""
        } else {
            "; if the poses look over- or under-confident, try companion.ekf_covariance = \"sqrt\""
        };
        (
            Severity::Info,
            format!(
                "GCS_MAVLINK::handle_odometry of ArduPilot {v}: {rule_text}; vouch rescales its \
                 covariance so that EKF3 gets the stated σ (companion.ekf_covariance = auto){extra}"
            ),
        )
    };
    c.push(Problem::stream(
        "ODOMETRY",
        Found::Text(format!("ArduPilot {v} reads posErr = {formula}")),
        "vouch's covariance rescaled for it",
        why,
        severity,
    ));
}

/// A covariance rule in words.
fn rule_name(r: IngestRule) -> &'static str {
    match r {
        IngestRule::CbrtSumSquares => "∛(c0² + c6² + c11²) (ArduPilot 4.1 – 4.7)",
        IngestRule::SqrtSum => "√(c0 + c6 + c11) (ArduPilot 4.8+)",
        IngestRule::PerAxis => "the per-axis variances (PX4; as stated)",
    }
}

fn ardupilot(c: &mut Ctx) {
    for name in ["AHRS_EKF_TYPE", "EK3_ENABLE", "EK2_ENABLE", "VISO_TYPE"] {
        c.table(name);
    }
    viso_hidden(c);
    ek3_posxy(c);
    for name in ["EK3_SRC1_VELXY", "EK3_SRC1_POSZ", "EK3_SRC1_VELZ"] {
        c.table(name);
    }
    ek3_yaw(c);
    if c.p("EK3_SRC1_YAW") == Some(1.0) {
        c.table("COMPASS_USE");
    }
    gps(c);
    viso_pos_noise(c);
    viso_yaw_noise(c);
    viso_delay(c);
    quality_min(c, "VISO_QUAL_MIN");
    c.table("VISO_SCALE");
    lever_arm(c, ["VISO_POS_X", "VISO_POS_Y", "VISO_POS_Z"]);
    serial_port(c);
}

/// ArduPilot lists a group's parameters only once its enable parameter is set
/// (AP_PARAM_FLAG_ENABLE on VISO_TYPE) and the autopilot rebooted.
fn viso_hidden(c: &mut Ctx) {
    let Some(t) = c.p("VISO_TYPE") else {
        return;
    };
    let listed = ["VISO_DELAY_MS", "VISO_POS_M_NSE", "VISO_POS_X"]
        .iter()
        .any(|n| c.p(n).is_some());
    if listed || !c.complete {
        return;
    }
    let why = if t == 0.0 {
        "the parameter list has VISO_TYPE but no other VISO_*: ArduPilot lists them only once \
         VISO_TYPE is set (AP_PARAM_FLAG_ENABLE) and the autopilot rebooted; set VISO_TYPE 1, \
         reboot and run the doctor again for VISO_POS_M_NSE, VISO_DELAY_MS, VISO_QUAL_MIN and \
         VISO_POS_X/Y/Z"
    } else {
        "VISO_TYPE is set but the other VISO_* are not listed yet: VISO_TYPE is read at boot, \
         reboot the autopilot and run the doctor again"
    };
    c.push(Problem::param(
        "VISO_*",
        Found::Text("not listed".into()),
        "listed",
        why,
        Severity::Info,
    ));
    // said once here rather than as skipped checks
    c.skipped.retain(|s| !s.starts_with("VISO_"));
    for n in [
        "VISO_POS_M_NSE",
        "VISO_YAW_M_NSE",
        "VISO_DELAY_MS",
        "VISO_QUAL_MIN",
        "VISO_SCALE",
        "VISO_POS_X",
    ] {
        c.skipped.push(format!("({n})"));
    }
}

fn ek3_posxy(c: &mut Ctx) {
    let name = "EK3_SRC1_POSXY";
    let Some(e) = c.entry(name) else { return };
    let Some(v) = c.value(name) else { return };
    if v == e.value {
        return;
    }
    let other = [2, 3]
        .into_iter()
        .find(|n| c.p(&format!("EK3_SRC{n}_POSXY")) == Some(e.value));
    let (why, severity) = match other {
        Some(n) => (
            format!(
                "{}; source set {n} has ExternalNav: vouch's poses are used only after switching \
                 to set {n} (an RCx_OPTION 90 switch, or MAV_CMD_SET_EKF_SOURCE_SET {n})",
                e.meaning(v).unwrap_or("another source is primary")
            ),
            Severity::Warning,
        ),
        None => (explain(e, v), e.severity),
    };
    c.push(Problem::param(
        name,
        Found::param(v),
        e.wanted_text(),
        why,
        severity,
    ));
}

fn ek3_yaw(c: &mut Ctx) {
    let name = "EK3_SRC1_YAW";
    let Some(e) = c.entry(name) else { return };
    let Some(v) = c.value(name) else { return };
    let severity = match v {
        x if x == e.value => return,
        x if x == 0.0 || x == 6.0 => Severity::Error,
        _ => Severity::Warning,
    };
    c.push(Problem::param(
        name,
        Found::param(v),
        e.wanted_text(),
        explain(e, v),
        severity,
    ));
}

/// GPS_TYPE (≤ 4.5) or GPS1_TYPE (4.6+): 0 for GNSS-denied; a warning, since a GPS can coexist
/// through source switching.
fn gps(c: &mut Ctx) {
    let name = match c.version {
        Some(v) if v.at_least(4, 6) => "GPS1_TYPE",
        Some(_) => "GPS_TYPE",
        None if c.p("GPS1_TYPE").is_some() => "GPS1_TYPE",
        None => "GPS_TYPE",
    };
    let Some(e) = c.entry(name) else { return };
    let Some(v) = c.value(name) else { return };
    if v == e.value {
        return;
    }
    let feeds = c.obs.senders_of("GPS_INPUT");
    let what = if v == 14.0 {
        let from = if feeds.is_empty() {
            "no GPS_INPUT in what was heard".to_string()
        } else {
            let list: Vec<String> = feeds
                .iter()
                .map(|((s, k), st)| format!("{s}/{k} sends GPS_INPUT at {:.1} Hz", st.rate_hz()))
                .collect();
            list.join(", ")
        };
        format!("{name} 14 = MAVLink GPS: a companion feeds the GPS ({from})")
    } else {
        format!("a GPS is configured ({name} {v})")
    };
    let source = if c.p("EK3_SRC1_POSXY") == Some(3.0) {
        "; with EK3_SRC1_POSXY 3 it is the EKF's position source, not vouch"
    } else {
        ""
    };
    c.push(Problem::param(
        name,
        Found::param(v),
        format!("{} for GNSS-denied use", e.wanted_text()),
        format!("{what}{source}; {}", e.why),
        e.severity,
    ));
}

/// vouch's position σ as the firmware derives it (posErr), the σ vouch states (√max(c0, c6)),
/// per pose seen on the link.
fn vouch_sigmas(c: &Ctx) -> Option<(Vec<f64>, Vec<f64>)> {
    use crate::tracker::pose::{PITCH, ROLL, XX, YAW, YY, ZZ};
    let d = &c.obs.vouch.diagonals;
    if d.is_empty() {
        return None;
    }
    let rule = IngestRule::of(&Firmware {
        family: c.ap.family,
        version: c.version,
    });
    let mut pos_err = Vec::with_capacity(d.len());
    let mut stated = Vec::with_capacity(d.len());
    for diag in d {
        let mut cov = [0.0f32; 21];
        for (i, k) in [XX, YY, ZZ, ROLL, PITCH, YAW].into_iter().enumerate() {
            cov[k] = diag[i];
        }
        let (p, _) = rule.noise(&cov);
        let s = f64::from(diag[0].max(diag[1])).sqrt();
        if p.is_finite() && s.is_finite() {
            pos_err.push(p);
            stated.push(s);
        }
    }
    (!pos_err.is_empty()).then_some((pos_err, stated))
}

/// A noise floor (VISO_POS_M_NSE, EKF2_EVP_NOISE) against vouch's σ.
fn noise_floor(c: &mut Ctx, name: &str, firmware: &str) {
    let Some(e) = c.entry(name) else { return };
    let Some(f) = c.value(name) else { return };
    let floor = param_f64(f);
    if floor <= f64::from(e.value) + 1e-6 {
        return;
    }
    let why = match vouch_sigmas(c) {
        Some((mut pos_err, mut stated)) => {
            let n = pos_err.len();
            let below = pos_err.iter().filter(|p| **p < floor).count();
            if below == 0 {
                return;
            }
            let p50 = median(&mut pos_err).unwrap_or(0.0);
            let s50 = median(&mut stated).unwrap_or(0.0);
            format!(
                "{}; {below} of vouch's {n} poses here ({:.0} %) were below it (σ p50 {s50:.3} m, \
                 as {firmware} reads it {p50:.3} m): {firmware} used the floor for them; set {}",
                e.why,
                100.0 * below as f64 / n as f64,
                e.wanted_text()
            )
        }
        None => format!(
            "{}; vouch's σ starts near 0 at the first pose and grows with the distance \
             travelled, so a floor of {floor} m hides it until it grows past {floor} m; set {}",
            e.why,
            e.wanted_text()
        ),
    };
    c.push(Problem::param(
        name,
        Found::param(f),
        e.wanted_text(),
        why,
        e.severity,
    ));
}

fn viso_pos_noise(c: &mut Ctx) {
    noise_floor(c, "VISO_POS_M_NSE", "EKF3");
}

fn viso_yaw_noise(c: &mut Ctx) {
    let name = "VISO_YAW_M_NSE";
    let Some(e) = c.entry(name) else { return };
    let Some(v) = c.value(name) else { return };
    if v == e.value {
        return;
    }
    c.push(Problem::param(
        name,
        Found::param(v),
        e.wanted_text(),
        e.why,
        e.severity,
    ));
}

fn viso_delay(c: &mut Ctx) {
    let name = "VISO_DELAY_MS";
    let Some(e) = c.entry(name) else { return };
    let Some(v) = c.value(name) else { return };
    let header = unsubtracted_header_ms(c.vs.serial_baud, c.vs.signed);
    let want = wanted_viso_delay_ms(c.vs.latency.ms, c.vs.serial_baud, c.vs.signed);
    let found = param_f64(v);
    if (found - want).abs() <= DELAY_TOLERANCE_MS {
        return;
    }
    let link =
        match c.vs.serial_baud {
            Some(b) => {
                format!(
            " + {header:.2} ms for the {} header/checksum bytes ArduPilot does not subtract \
             at {b} baud (it takes off the payload's own serial time)",
            MAVLINK2_OVERHEAD_BYTES + if c.vs.signed { MAVLINK2_SIGNATURE_BYTES } else { 0 }
        )
            }
            None => String::new(),
        };
    c.push(Problem::param(
        name,
        Found::param(v),
        format!("{want}"),
        format!(
            "{}; vouch's minimum capture → send latency {:.1} ms ({}){link}: with {found} ms \
             EKF3 fuses each pose {:.0} ms off its capture time",
            e.why,
            c.vs.latency.ms,
            c.vs.latency.source,
            (found - want).abs()
        ),
        e.severity,
    ));
}

/// VISO_QUAL_MIN (ArduPilot 4.5+) or EKF2_EV_QMIN (PX4).
fn quality_min(c: &mut Ctx, name: &str) {
    let Some(e) = c.entry(name) else { return };
    let Some(q) = c.value(name) else { return };
    let vpe = c.vs.output == PoseOutput::VisionPositionEstimate;
    let threshold_on = if c.ap.family == Family::Px4 {
        q > 0.0
    } else {
        q >= 1.0
    };
    if vpe && threshold_on {
        let unverified = if c.ap.family == Family::Px4 {
            " (UNVERIFIED for PX4: the quality its receiver gives VPE)"
        } else {
            ""
        };
        c.push(Problem::param(
            name,
            Found::param(q),
            e.wanted_text(),
            format!(
                "vouch sends VISION_POSITION_ESTIMATE (companion.output), which carries no \
                 quality and counts as 0{unverified}: {name} {q} drops every pose; set 0, or \
                 send ODOMETRY"
            ),
            Severity::Error,
        ));
        return;
    }
    if q <= QUALITY_MIN_SANE {
        return;
    }
    let seen = &c.obs.vouch.quality;
    let here = if seen.is_empty() {
        String::new()
    } else {
        let below = seen.iter().filter(|x| f32::from(**x) < q).count();
        format!(
            " ({below} of vouch's {} poses here were below it)",
            seen.len()
        )
    };
    c.push(Problem::param(
        name,
        Found::param(q),
        format!("{} (or ≤ {QUALITY_MIN_SANE})", e.wanted_text()),
        format!(
            "{}: {name} {q} drops the poses of frames with fewer than {q} inliers{here}, whose \
             larger σ vouch already states",
            e.why
        ),
        e.severity,
    ));
}

/// VISO_POS_X/Y/Z or EKF2_EV_POS_X/Y/Z: shown; all zero is probably not the mount.
fn lever_arm(c: &mut Ctx, names: [&str; 3]) {
    let vals: Vec<Option<f32>> = names.iter().map(|n| c.p(n)).collect();
    let [Some(x), Some(y), Some(z)] = vals[..] else {
        return;
    };
    let label = names[0].trim_end_matches('X').to_string() + "X/Y/Z";
    let found = Found::Text(format!("{x}, {y}, {z}"));
    let why = if x == 0.0 && y == 0.0 && z == 0.0 {
        "set to the camera's offset from the IMU/CG (FRD, m): the EKF corrects vouch's position \
         for the lever arm as the vehicle rotates"
    } else {
        "the camera's offset from the IMU/CG (FRD, m) the EKF corrects for: check it matches \
         the mount"
    };
    c.push(Problem::param(
        &label,
        found,
        "the camera's offset (FRD, m)",
        why,
        Severity::Info,
    ));
}

/// ArduPilot's SERIALn_BAUD codes (AP_SerialManager::map_baudrate): the baud rate.
pub fn baud_of_code(code: f32) -> Option<u32> {
    let c = code as i64;
    Some(match c {
        1 => 1200,
        2 => 2400,
        4 => 4800,
        9 => 9600,
        19 => 19_200,
        38 => 38_400,
        57 => 57_600,
        100 => 100_000,
        111 => 111_100,
        115 => 115_200,
        230 => 230_400,
        256 => 256_000,
        460 => 460_800,
        500 => 500_000,
        921 => 921_600,
        1500 => 1_500_000,
        2000 => 2_000_000,
        c if c > 2000 => u32::try_from(c).ok()?,
        _ => return None,
    })
}

/// vouch on a serial link: the autopilot's MAVLink port at that baud, if one is obvious.
fn serial_port(c: &mut Ctx) {
    let Some(baud) = c.vs.serial_baud else {
        return;
    };
    let ports: Vec<(u8, f32, f32)> = (1..=9u8)
        .filter_map(|n| {
            let p = c.p(&format!("SERIAL{n}_PROTOCOL"))?;
            let b = c.p(&format!("SERIAL{n}_BAUD"))?;
            Some((n, p, b))
        })
        .collect();
    if ports.is_empty() {
        return;
    }
    let mavlink: Vec<&(u8, f32, f32)> = ports
        .iter()
        .filter(|(_, p, _)| *p == 1.0 || *p == 2.0)
        .collect();
    let at_baud: Vec<&&(u8, f32, f32)> = mavlink
        .iter()
        .filter(|(_, _, b)| baud_of_code(*b) == Some(baud))
        .collect();
    match at_baud[..] {
        [] => {
            let list: Vec<String> = mavlink
                .iter()
                .map(|(n, _, b)| {
                    format!(
                        "SERIAL{n} at {}",
                        baud_of_code(*b).map_or(format!("code {b}"), |x| x.to_string())
                    )
                })
                .collect();
            c.push(Problem::param(
                "SERIALn_BAUD",
                Found::Text(if list.is_empty() {
                    "no MAVLink serial port".into()
                } else {
                    list.join(", ")
                }),
                format!("a MAVLink port at {baud}"),
                format!(
                    "vouch's link is a serial port at {baud} baud, but no SERIALn with protocol \
                     1 or 2 is set to that speed: set SERIALn_BAUD on the port wired to the \
                     companion (921 = 921600) and SERIALn_PROTOCOL 2"
                ),
                Severity::Warning,
            ));
        }
        [(n, p, _)] if *p == 1.0 => c.push(Problem::param(
            &format!("SERIAL{n}_PROTOCOL"),
            Found::param(*p),
            "2",
            format!(
                "SERIAL{n} is the only MAVLink port at {baud} baud, so probably vouch's: \
                 MAVLink 1 cannot carry ODOMETRY (message 331): set SERIAL{n}_PROTOCOL 2"
            ),
            Severity::Warning,
        )),
        [(n, _, _)] => c.push(Problem::param(
            &format!("SERIAL{n}_PROTOCOL"),
            Found::param(2.0),
            "2",
            format!("SERIAL{n} is the only MAVLink 2 port at {baud} baud: probably vouch's port"),
            Severity::Info,
        )),
        _ => {}
    }
}

fn px4(c: &mut Ctx) {
    ev_ctrl(c);
    ev_delay(c);
    c.table("EKF2_EV_NOISE_MD");
    noise_floor(c, "EKF2_EVP_NOISE", "EKF2");
    quality_min(c, "EKF2_EV_QMIN");
    c.table("EKF2_HGT_REF");
    c.table("EKF2_HGT_MODE");
    c.table("EKF2_GPS_CTRL");
    lever_arm(c, ["EKF2_EV_POS_X", "EKF2_EV_POS_Y", "EKF2_EV_POS_Z"]);
}

/// EKF2_EV_CTRL (1.14+) or, on older PX4, EKF2_AID_MASK, by which one the autopilot has.
fn ev_ctrl(c: &mut Ctx) {
    let (name, pos_bit, yaw_bit, vel_bit, hgt_bit) = if c.p("EKF2_EV_CTRL").is_some() {
        ("EKF2_EV_CTRL", 1u32, 8u32, 4u32, 2u32)
    } else if c.p("EKF2_AID_MASK").is_some() {
        ("EKF2_AID_MASK", 8, 16, 256, 0)
    } else {
        if c.complete {
            c.push(Problem::param(
                "EKF2_EV_CTRL",
                Found::Missing,
                "1",
                "neither EKF2_EV_CTRL (1.14+) nor EKF2_AID_MASK (≤ 1.13) is in the complete \
                 parameter list: EKF2 does not run (check EKF2_EN / SYS_MC_EST_GROUP)",
                Severity::Error,
            ));
        } else {
            c.skipped.push("EKF2_EV_CTRL".into());
        }
        return;
    };
    let Some(e) = c.entry(name) else {
        // the name of the other release (a version that disagrees with its parameters)
        return;
    };
    let Some(v) = c.p(name) else { return };
    let bits = if v >= 0.0 && v.fract() == 0.0 && v <= 65_535.0 {
        v as u32
    } else {
        0
    };
    let mut notes = Vec::new();
    let mut severity = None;
    if bits & pos_bit == 0 {
        notes.push(format!(
            "bit {} (horizontal position) is off: vouch's poses are not fused",
            pos_bit.trailing_zeros()
        ));
        severity = Some(Severity::Error);
    }
    if bits & yaw_bit != 0 {
        notes.push(format!(
            "bit {} (yaw) feeds PX4's own yaw back through vouch",
            yaw_bit.trailing_zeros()
        ));
        severity.get_or_insert(Severity::Warning);
    }
    if hgt_bit != 0 && bits & hgt_bit != 0 {
        notes.push("bit 1 (vertical position): vouch's z is not a height measurement".into());
        severity.get_or_insert(Severity::Warning);
    }
    if bits & vel_bit != 0 {
        notes.push(format!(
            "bit {} (velocity): vouch sends none (NaN), nothing is fused",
            vel_bit.trailing_zeros()
        ));
        severity.get_or_insert(Severity::Info);
    }
    let Some(severity) = severity else {
        return;
    };
    c.push(Problem::param(
        name,
        Found::param(v),
        e.wanted_text(),
        format!("{}; {}", notes.join("; "), e.why),
        severity,
    ));
}

/// EKF2_EV_DELAY: with TIMESYNC PX4 stamps ODOMETRY at vouch's capture time, so 0; without,
/// at arrival, so vouch's latency.
fn ev_delay(c: &mut Ctx) {
    let name = "EKF2_EV_DELAY";
    let Some(e) = c.entry(name) else { return };
    let Some(v) = c.value(name) else { return };
    let found = param_f64(v);
    let timesync = c.obs.stream("TIMESYNC").is_some();
    let (want, how) = if timesync {
        (
            f64::from(e.value),
            "PX4 talks TIMESYNC here, and maps ODOMETRY.time_usec onto its clock with it \
             (mavlink_receiver sync_stamp, after the research notes: UNVERIFIED), so the stamp is \
             vouch's capture time already"
                .to_string(),
        )
    } else {
        (
            c.vs.latency.ms.round().clamp(0.0, 300.0),
            format!(
                "no TIMESYNC from PX4 was heard: PX4 then stamps ODOMETRY on arrival (UNVERIFIED), \
                 so the delay is vouch's latency, {:.1} ms ({})",
                c.vs.latency.ms, c.vs.latency.source
            ),
        )
    };
    if (found - want).abs() <= DELAY_TOLERANCE_MS {
        return;
    }
    c.push(Problem::param(
        name,
        Found::param(v),
        format!("{want}"),
        format!("{}; {how}: set {want}", e.why),
        e.severity,
    ));
}

/// RNGFNDn parameter names: RNGFND1 … RNGFND9, RNGFNDA.
fn rangefinder_prefixes() -> impl Iterator<Item = String> {
    (1..=9)
        .map(|n| format!("RNGFND{n}"))
        .chain(std::iter::once("RNGFNDA".to_string()))
}

/// Serial rangefinder types (they need a SERIALn_PROTOCOL 9 port), from RNGFND1_TYPE's values.
const SERIAL_RANGEFINDERS: &[(u8, &str)] = &[
    (8, "LightWare serial"),
    (11, "uAvionix USD1 serial"),
    (12, "LeddarOne"),
    (13, "MaxBotix serial"),
    (17, "NMEA"),
    (18, "WASP-LRF"),
    (19, "Benewake TF02"),
    (20, "Benewake serial"),
    (23, "Blue Robotics Ping"),
    (26, "Lanbao PSK-CM8JL65-CC5"),
    (27, "Benewake TF03"),
    (29, "LeddarVu8 serial"),
    (35, "TeraRanger serial"),
    (41, "JRE serial"),
];

fn rangefinder(c: &mut Ctx) {
    const WANT: &str = "orientation 25 (down)";
    if !c.vs.own_rangefinder.is_empty() {
        c.push(Problem::stream(
            "DISTANCE_SENSOR",
            Found::Text("not needed".into()),
            WANT,
            format!(
                "vouch reads its own rangefinder (companion.rangefinder = \"{}\"): the \
                 autopilot's DISTANCE_SENSOR is not used",
                c.vs.own_rangefinder
            ),
            Severity::Info,
        ));
        return;
    }
    let ap = (c.ap.system, c.ap.component);
    let trusted =
        |k: &(u8, u8)| *k == ap || (k.0 == ap.0 && c.vs.rangefinder_component == Some(k.1));
    let mut down = 0u64;
    let mut orientations = std::collections::BTreeSet::new();
    let mut foreign_down = Vec::new();
    for (k, s) in &c.obs.senders {
        if s.distance.count() == 0 {
            continue;
        }
        if trusted(k) {
            down += s.distance.down();
            orientations.extend(s.distance.by_orientation.keys().copied());
        } else if s.distance.down() > 0 {
            foreign_down.push(*k);
        }
    }
    if down > 0 {
        return;
    }
    if !orientations.is_empty() {
        let o: Vec<String> = orientations.iter().map(u8::to_string).collect();
        c.push(Problem::stream(
            "DISTANCE_SENSOR",
            Found::Text(format!("orientation {}", o.join(", "))),
            WANT,
            "the autopilot's DISTANCE_SENSOR faces elsewhere: vouch uses only a downward range; \
             set RNGFNDn_ORIENT 25 on the downward sensor (or mount one facing down)",
            Severity::Error,
        ));
        return;
    }
    if let Some((s, k)) = foreign_down.first() {
        let fix = if *s == ap.0 {
            format!("set companion.rangefinder_component_id = {k}")
        } else {
            format!(
                "it is another system's ({s}): send it through the autopilot (RNGFND1_TYPE 10, \
                 MAVLink)"
            )
        };
        c.push(Problem::stream(
            "DISTANCE_SENSOR",
            Found::Text(format!("from {s}/{k} only")),
            format!("{WANT} from the autopilot"),
            format!(
                "a downward DISTANCE_SENSOR arrives from {s}/{k}, but vouch takes only the \
                 autopilot's ({}/{}): {fix}",
                ap.0, ap.1
            ),
            Severity::Error,
        ));
        return;
    }
    let rangefinder_173 = c.obs.stream("RANGEFINDER").map_or(0, |s| s.count);
    if rangefinder_173 > 0 {
        c.push(Problem::stream(
            "DISTANCE_SENSOR",
            Found::Missing,
            WANT,
            format!(
                "only RANGEFINDER (173) arrives ({rangefinder_173}): vouch uses it, stamped on \
                 arrival (it has no time stamp and no orientation); DISTANCE_SENSOR is better: \
                 let vouch ask for it (SET_MESSAGE_INTERVAL 132) or raise SRn_EXTRA3"
            ),
            Severity::Warning,
        ));
        return;
    }
    if c.ap.family != Family::ArduPilot {
        c.push(Problem::stream(
            "DISTANCE_SENSOR",
            Found::Missing,
            WANT,
            "vouch needs a downward range: the autopilot sent no DISTANCE_SENSOR; configure a \
             distance sensor facing down and let vouch ask for the stream (it sends \
             SET_MESSAGE_INTERVAL 132)",
            Severity::Error,
        ));
        return;
    }
    // ArduPilot: which rangefinders are configured?
    let configured: Vec<(String, f32, Option<f32>)> = rangefinder_prefixes()
        .filter_map(|p| {
            let t = c.p(&format!("{p}_TYPE"))?;
            (t != 0.0).then(|| (p.clone(), t, c.p(&format!("{p}_ORIENT"))))
        })
        .collect();
    let sub = c.ap.vehicle == Vehicle::Submarine;
    if configured.is_empty() {
        let type_now = c.p("RNGFND1_TYPE");
        if type_now.is_none() && !c.complete {
            c.push(Problem::stream(
                "DISTANCE_SENSOR",
                Found::Missing,
                WANT,
                "vouch needs a downward range and none arrived; the rangefinder parameters were \
                 not heard, so why is not known: check RNGFND1_TYPE and RNGFND1_ORIENT 25",
                Severity::Error,
            ));
            return;
        }
        let example = if sub {
            "23 for the Blue Robotics Ping sonar, on a serial port with SERIALn_PROTOCOL 9"
        } else {
            "your sensor's type"
        };
        c.push(Problem::param(
            "RNGFND1_TYPE",
            type_now.map_or(Found::Missing, Found::param),
            "a downward rangefinder",
            format!(
                "vouch needs a downward range and no rangefinder is configured: configure \
                 RNGFND1_TYPE ({example}), RNGFND1_ORIENT 25"
            ),
            Severity::Error,
        ));
        return;
    }
    let Some((prefix, t, _)) = configured
        .iter()
        .find(|(_, _, o)| *o == Some(f32::from(DOWN)))
    else {
        let list: Vec<String> = configured
            .iter()
            .map(|(p, _, o)| {
                format!(
                    "{p}_ORIENT {}",
                    o.map_or("not heard".to_string(), |v| v.to_string())
                )
            })
            .collect();
        c.push(Problem::param(
            &format!("{}_ORIENT", configured[0].0),
            configured[0].2.map_or(Found::Missing, Found::param),
            "25",
            format!(
                "no configured rangefinder faces down ({}): vouch needs a downward range; set \
                 RNGFNDn_ORIENT 25 on the downward one",
                list.join(", ")
            ),
            Severity::Error,
        ));
        return;
    };
    // configured, facing down, and still no DISTANCE_SENSOR: say what can be told
    let extra3: Vec<String> = ["AHRS", "EKF_STATUS_REPORT", "SYSTEM_TIME", "VIBRATION"]
        .iter()
        .filter_map(|n| {
            c.obs
                .stream(n)
                .filter(|s| s.count > 1)
                .map(|s| format!("{n} at {:.1} Hz", s.rate_hz()))
        })
        .collect();
    let stream = if extra3.is_empty() {
        "the EXTRA3 group is silent on this link: set SRn_EXTRA3 (e.g. 10) on the companion's \
         port, or let vouch ask (it sends SET_MESSAGE_INTERVAL 132)"
            .to_string()
    } else {
        format!(
            "the EXTRA3 group that carries it streams ({}), so the autopilot has no reading to \
             send: ArduPilot sends DISTANCE_SENSOR only for a rangefinder it detected",
            extra3.join(", ")
        )
    };
    let ti = *t as u8;
    let serial = SERIAL_RANGEFINDERS.iter().find(|(k, _)| *k == ti);
    let ports: Vec<f32> = (0..=9u8)
        .filter_map(|n| c.p(&format!("SERIAL{n}_PROTOCOL")))
        .collect();
    let hint = match serial {
        Some((_, what)) if !ports.is_empty() && !ports.contains(&9.0) => format!(
            "; {prefix}_TYPE {t} ({what}) is a serial sensor, but no SERIALn_PROTOCOL is 9 \
             (Rangefinder): set it on the sensor's port (and its SERIALn_BAUD)"
        ),
        Some((_, what)) => format!(
            "; {prefix}_TYPE {t} ({what}) is a serial sensor: check the port with \
             SERIALn_PROTOCOL 9 and its baud"
        ),
        None if ti == 10 => format!(
            "; {prefix}_TYPE 10 takes DISTANCE_SENSOR from another MAVLink component (a sonar \
             or DVL driver): nothing came from one"
        ),
        None => String::new(),
    };
    c.push(Problem::stream(
        "DISTANCE_SENSOR",
        Found::Missing,
        WANT,
        format!(
            "{prefix}_TYPE {t} with {prefix}_ORIENT 25 is configured but no DISTANCE_SENSOR \
             arrives: {stream}{hint}; check the sensor's wiring and power"
        ),
        Severity::Error,
    ));
}

fn attitude_stream(c: &mut Ctx) {
    let group = if c.ap.family == Family::ArduPilot {
        " (ArduPilot: the EXTRA1 group, SRn_EXTRA1)"
    } else {
        ""
    };
    let asked = if c.vs.live {
        " (the doctor asked for 50 Hz, as vouch does)"
    } else {
        ""
    };
    match c.obs.stream("ATTITUDE") {
        None => c.push(Problem::stream(
            "ATTITUDE",
            Found::Missing,
            format!("≥ {ATTITUDE_MIN_HZ} Hz"),
            format!(
                "vouch needs the autopilot's attitude for every frame (and echoes it in \
                 ODOMETRY){asked}: stream ATTITUDE{group}, or let vouch ask (it sends \
                 SET_MESSAGE_INTERVAL 30 at 50 Hz)"
            ),
            Severity::Error,
        )),
        Some(s) if s.rate_hz() < ATTITUDE_MIN_HZ * (1.0 - RATE_TOLERANCE) => {
            let r = s.rate_hz();
            let gap = if r > 0.0 {
                format!(", {:.0} ms apart", 1e3 / r)
            } else {
                String::new()
            };
            c.push(Problem::stream(
                "ATTITUDE",
                Found::Text(format!("{r:.1} Hz")),
                format!("≥ {ATTITUDE_MIN_HZ} Hz (20 – 50)"),
                format!(
                    "vouch interpolates the attitude at each frame's time: at {r:.1} Hz the \
                     samples are coarse{gap}{asked}; raise the rate{group} (vouch asks for \
                     50 Hz with SET_MESSAGE_INTERVAL)"
                ),
                Severity::Warning,
            ));
        }
        Some(_) => {}
    }
}

fn origin(c: &mut Ctx) {
    if let Some(o) = c.obs.autopilot_sender().and_then(|s| s.origin) {
        c.push(Problem::stream(
            "GPS_GLOBAL_ORIGIN",
            Found::Text(format!(
                "{:.6}, {:.6}, {:.2} m",
                o.lat_deg, o.lon_deg, o.alt_m
            )),
            "set",
            "the EKF origin is set: the EKF can use vouch's poses for position (an origin is set \
             once; a later SET_GPS_GLOBAL_ORIGIN is ignored)",
            Severity::Info,
        ));
        return;
    }
    let gps_off = match c.ap.family {
        Family::ArduPilot => {
            let t = c.p("GPS1_TYPE").or(c.p("GPS_TYPE"));
            t.is_none_or(|t| t == 0.0)
        }
        Family::Px4 => c.p("EKF2_GPS_CTRL").is_none_or(|t| t == 0.0),
        _ => true,
    };
    if !gps_off {
        c.push(Problem::stream(
            "GPS_GLOBAL_ORIGIN",
            Found::Missing,
            "set",
            "no EKF origin was heard; with a GPS configured, the first fix sets it",
            Severity::Info,
        ));
        return;
    }
    let vouch = match c.vs.origin {
        Some(o) => format!(
            "companion.origin = [{}, {}, {}] is set: vouch sends it (SET_GPS_GLOBAL_ORIGIN and \
             MAV_CMD_DO_SET_GLOBAL_ORIGIN) when the autopilot has none 3 s after it is found",
            o[0], o[1], o[2]
        ),
        None => "set companion.origin = [lat, lon, alt_m] in vouch's config (vouch then sends \
                 SET_GPS_GLOBAL_ORIGIN) or set it in the ground station (Mission Planner: \
                 right-click the map, \"Set EKF Origin Here\")"
            .into(),
    };
    let asked = if c.vs.live {
        " (asked for with MAV_CMD_REQUEST_MESSAGE 49: no answer)"
    } else {
        ""
    };
    c.push(Problem::stream(
        "GPS_GLOBAL_ORIGIN",
        Found::Missing,
        "an EKF origin",
        format!(
            "no EKF origin{asked} and no GPS: the EKF needs an origin before it navigates on \
             vouch's poses; {vouch}"
        ),
        Severity::Warning,
    ));
}

/// vouch's own poses, when they were on the link or in the log.
fn vouch_poses(c: &mut Ctx) {
    let v = &c.obs.vouch;
    let (name, st) = if v.odometry.count > 0 {
        ("ODOMETRY", v.odometry)
    } else if v.vision_position_estimate.count > 0 {
        ("VISION_POSITION_ESTIMATE", v.vision_position_estimate)
    } else {
        return;
    };
    let from = v.system.map_or("?".to_string(), |s| s.to_string());
    if v.wrong_frames > 0 && c.ap.family == Family::ArduPilot {
        c.push(Problem::stream(
            name,
            Found::Text(format!("{} with other frames", v.wrong_frames)),
            "frame_id LOCAL_FRD (20), child_frame_id BODY_FRD (12)",
            "ArduPilot drops ODOMETRY in any other frame (GCS_MAVLINK::handle_odometry)",
            Severity::Error,
        ));
    }
    let r = st.rate_hz();
    if r > EKF3_MAX_EXTNAV_HZ * (1.0 + RATE_TOLERANCE) && c.ap.family == Family::ArduPilot {
        c.push(Problem::stream(
            name,
            Found::Text(format!("{r:.1} Hz")),
            format!("≤ {EKF3_MAX_EXTNAV_HZ} Hz"),
            "EKF3 drops external-navigation samples closer than 20 ms (extNavIntervalMin_ms): \
             above 50 Hz some poses are dropped; lower the camera rate",
            Severity::Warning,
        ));
    }
    let sigma = match vouch_sigmas(c) {
        Some((mut p, mut s)) => format!(
            ", σ p50 {:.3} m (as the firmware reads it {:.3} m)",
            median(&mut s).unwrap_or(0.0),
            median(&mut p).unwrap_or(0.0)
        ),
        None => String::new(),
    };
    let mut q: Vec<f64> = v.quality.iter().map(|x| f64::from(*x)).collect();
    let quality = median(&mut q).map_or(String::new(), |m| format!(", quality p50 {m}"));
    c.push(Problem::stream(
        name,
        Found::Text(format!("{} from {from}/197 at {r:.1} Hz", st.count)),
        "vouch's poses",
        format!("vouch's poses were on the link{sigma}{quality}"),
        Severity::Info,
    ));
}

/// Checks skipped for want of parameters, said once.
fn params_summary(c: &mut Ctx) {
    if !matches!(c.ap.family, Family::ArduPilot | Family::Px4) {
        return;
    }
    let s = c.obs.autopilot_sender();
    let have = s.map_or(0, |s| s.params.len());
    let count = s.and_then(|s| s.param_count);
    let from = if c.vs.live {
        "on the link"
    } else {
        "in the log"
    };
    if !c.any_params {
        let names: Vec<&str> = wanted::table(c.ap.family)
            .iter()
            .filter(|e| e.applies(c.ap.vehicle, c.version))
            .map(|e| e.name)
            .collect();
        c.push(Problem::param(
            "parameters",
            Found::Text("none".into()),
            "the autopilot's parameter list",
            format!(
                "parameters not {from}: the checks that need them were skipped: {}{}",
                names.join(", "),
                if c.vs.live {
                    " (vouch asked with PARAM_REQUEST_LIST)"
                } else {
                    " (a log holds them if the ground station downloaded them while logging)"
                }
            ),
            Severity::Warning,
        ));
        return;
    }
    if c.complete || c.skipped.is_empty() {
        return;
    }
    let of = count.map_or(String::new(), |n| format!(" of {n}"));
    c.push(Problem::param(
        "parameters",
        Found::Text(format!("{have}{of}")),
        "the autopilot's parameter list",
        format!(
            "{have}{of} parameters {from}: the checks of those absent were skipped: {}",
            c.skipped.join(", ")
        ),
        Severity::Info,
    ));
}

/// The version as the header says it, with where it came from.
pub fn version_text(obs: &Observations) -> Option<String> {
    obs.version().map(|(v, src)| match src {
        VersionSource::AutopilotVersion => v.to_string(),
        VersionSource::Statustext => format!("{v} (from its banner)"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::*;
    use vouch_hal::mavio::MavHeader;

    fn h(sys: u32, comp: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        }
    }

    /// An autopilot that said `params` (a complete list) and streamed ATTITUDE at 50 Hz.
    fn autopilot(
        ap: MavAutopilot,
        t: MavType,
        version: u32,
        params: &[(&str, f32)],
    ) -> Observations {
        let mut o = Observations::default();
        o.add(
            0,
            &h(1, 1),
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: ap,
                mavtype: t,
                ..Default::default()
            }),
        );
        o.add(
            0,
            &h(1, 1),
            &MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                flight_sw_version: version,
                ..Default::default()
            }),
        );
        for (i, (n, v)) in params.iter().enumerate() {
            o.add(
                1,
                &h(1, 1),
                &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                    param_id: (*n).into(),
                    param_value: *v,
                    param_count: params.len() as u16,
                    param_index: i as u16,
                    ..Default::default()
                }),
            );
        }
        for k in 0..250u64 {
            o.add(
                k * 20_000,
                &h(1, 1),
                &MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
            );
        }
        o
    }

    fn distance(o: &mut Observations, from: (u32, u8), orientation: MavSensorOrientation) {
        for k in 0..50u64 {
            o.add(
                k * 100_000,
                &h(from.0, from.1),
                &MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    current_distance: 300,
                    orientation,
                    ..Default::default()
                }),
            );
        }
    }

    const GOOD_COPTER: &[(&str, f32)] = &[
        ("AHRS_EKF_TYPE", 3.0),
        ("EK3_ENABLE", 1.0),
        ("VISO_TYPE", 1.0),
        ("VISO_POS_X", 0.05),
        ("VISO_POS_Y", 0.0),
        ("VISO_POS_Z", 0.1),
        ("VISO_DELAY_MS", 10.0),
        ("VISO_POS_M_NSE", 0.1),
        ("VISO_YAW_M_NSE", 0.2),
        ("VISO_QUAL_MIN", 0.0),
        ("VISO_SCALE", 1.0),
        ("EK3_SRC1_POSXY", 6.0),
        ("EK3_SRC1_VELXY", 0.0),
        ("EK3_SRC1_POSZ", 1.0),
        ("EK3_SRC1_VELZ", 0.0),
        ("EK3_SRC1_YAW", 1.0),
        ("COMPASS_USE", 1.0),
        ("GPS1_TYPE", 0.0),
        ("RNGFND1_TYPE", 8.0),
        ("RNGFND1_ORIENT", 25.0),
    ];

    fn copter(params: &[(&str, f32)]) -> Observations {
        autopilot(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
            0x0406_02FF,
            params,
        )
    }

    fn with(
        base: &[(&'static str, f32)],
        changes: &[(&'static str, f32)],
    ) -> Vec<(&'static str, f32)> {
        let mut v: Vec<(&str, f32)> = base.to_vec();
        for (n, x) in changes {
            match v.iter_mut().find(|(k, _)| k == n) {
                Some(e) => e.1 = *x,
                None => v.push((n, *x)),
            }
        }
        v
    }

    fn named<'a>(p: &'a [Problem], name: &str) -> Option<&'a Problem> {
        p.iter().find(|p| p.subject.name() == name)
    }

    fn errors(p: &[Problem]) -> Vec<String> {
        p.iter()
            .filter(|p| p.severity == Severity::Error)
            .map(|p| p.to_string())
            .collect()
    }

    #[test]
    fn a_good_copter_has_no_errors_or_warnings() {
        let mut o = copter(GOOD_COPTER);
        distance(
            &mut o,
            (1, 1),
            MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        );
        let p = check(&o, &VouchSide::default());
        let bad: Vec<String> = p
            .iter()
            .filter(|p| p.severity != Severity::Info && p.subject.name() != "GPS_GLOBAL_ORIGIN")
            .map(|p| p.to_string())
            .collect();
        assert!(bad.is_empty(), "{bad:#?}");
        // the origin is a warning (no GPS, none heard), the lever arm and covariance rule info
        assert_eq!(
            named(&p, "GPS_GLOBAL_ORIGIN").map(|p| p.severity),
            Some(Severity::Warning)
        );
        let arm = named(&p, "VISO_POS_X/Y/Z").expect("lever arm");
        assert_eq!(arm.found, Found::Text("0.05, 0, 0.1".into()));
        assert!(named(&p, "ODOMETRY").is_some_and(|p| p.why.contains("∛")));
    }

    #[test]
    fn each_wrong_parameter_is_named_with_its_fix() {
        let cases: &[(&str, f32, Severity, &str)] = &[
            ("VISO_TYPE", 0.0, Severity::Error, "poses are ignored"),
            (
                "EK3_SRC1_POSXY",
                3.0,
                Severity::Error,
                "GPS is the position source",
            ),
            ("EK3_SRC1_YAW", 6.0, Severity::Error, "its own yaw back"),
            ("EK3_SRC1_YAW", 2.0, Severity::Warning, "dual-antenna"),
            ("EK3_SRC1_VELXY", 6.0, Severity::Warning, "never arrives"),
            ("EK3_SRC1_POSZ", 6.0, Severity::Warning, "echoes"),
            ("AHRS_EKF_TYPE", 2.0, Severity::Error, "EKF2"),
            ("VISO_SCALE", 2.0, Severity::Warning, "metres"),
            ("VISO_QUAL_MIN", 50.0, Severity::Warning, "inliers"),
            ("VISO_DELAY_MS", 100.0, Severity::Warning, "latency"),
            ("VISO_POS_M_NSE", 0.5, Severity::Warning, "near 0"),
            ("GPS1_TYPE", 1.0, Severity::Warning, "GNSS-denied"),
        ];
        for (name, v, sev, text) in cases {
            let o = copter(&with(GOOD_COPTER, &[(name, *v)]));
            let p = check(&o, &VouchSide::default());
            let got = named(&p, name).unwrap_or_else(|| panic!("{name} {v}: {p:#?}"));
            assert_eq!(got.severity, *sev, "{got}");
            assert_eq!(got.found, Found::param(*v), "{got}");
            assert!(got.why.contains(text), "{name}: {got}");
        }
        // ExternalNav in source set 2 only: a warning naming the switch
        let o = copter(&with(
            GOOD_COPTER,
            &[("EK3_SRC1_POSXY", 3.0), ("EK3_SRC2_POSXY", 6.0)],
        ));
        let p = check(&o, &VouchSide::default());
        let s = named(&p, "EK3_SRC1_POSXY").expect("posxy");
        assert_eq!(s.severity, Severity::Warning);
        assert!(s.why.contains("set 2"), "{s}");
    }

    #[test]
    fn quality_floor_and_delay_follow_vouchs_side() {
        let vpe = VouchSide {
            output: PoseOutput::VisionPositionEstimate,
            ..VouchSide::default()
        };
        let o = copter(&with(GOOD_COPTER, &[("VISO_QUAL_MIN", 1.0)]));
        assert!(named(&check(&o, &VouchSide::default()), "VISO_QUAL_MIN").is_none());
        let p = check(&o, &vpe);
        let q = named(&p, "VISO_QUAL_MIN").expect("qual");
        assert_eq!(q.severity, Severity::Error, "{q}");
        // 57600 baud: 12 header bytes take 2.08 ms; a 30 ms latency wants 32
        assert!((unsubtracted_header_ms(Some(57_600), false) - 2.0833).abs() < 1e-3);
        assert!((unsubtracted_header_ms(Some(57_600), true) - 4.34).abs() < 1e-2);
        assert_eq!(wanted_viso_delay_ms(30.0, Some(57_600), false), 32.0);
        assert_eq!(wanted_viso_delay_ms(DEFAULT_LATENCY_MS, None, false), 10.0);
        assert_eq!(wanted_viso_delay_ms(400.0, None, false), 250.0);
        let slow = VouchSide {
            latency: Latency {
                ms: 30.0,
                source: "--latency-ms".into(),
            },
            serial_baud: Some(57_600),
            ..VouchSide::default()
        };
        let o = copter(GOOD_COPTER);
        let d = check(&o, &slow);
        let d = named(&d, "VISO_DELAY_MS").expect("delay");
        assert_eq!(d.wanted, "32");
        assert!(d.why.contains("57600 baud"), "{d}");
        // the table's shipped value is what the default latency wants off serial
        let e = wanted::lookup(Family::ArduPilot, Vehicle::Copter, None, "VISO_DELAY_MS")
            .expect("entry");
        assert_eq!(
            f64::from(e.value),
            wanted_viso_delay_ms(DEFAULT_LATENCY_MS, None, false)
        );
    }

    #[test]
    fn the_floor_is_judged_against_vouchs_stated_sigma_when_poses_were_seen() {
        let mut o = copter(&with(GOOD_COPTER, &[("VISO_POS_M_NSE", 0.3)]));
        for k in 0..10u64 {
            // σ 0.05 m … 0.5 m
            let s = 0.05 * (k + 1) as f32;
            let mut cov = [0.0f32; 21];
            cov[0] = s * s;
            cov[6] = s * s;
            cov[11] = 0.01;
            o.add(
                k,
                &h(1, crate::mavlink::COMPONENT_ID),
                &MavMessage::ODOMETRY(ODOMETRY_DATA {
                    pose_covariance: cov,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    quality: 60,
                    ..Default::default()
                }),
            );
        }
        let p = check(&o, &VouchSide::default());
        let f = named(&p, "VISO_POS_M_NSE").expect("floor");
        assert!(f.why.contains("of vouch's 10 poses"), "{f}");
        let seen = p
            .iter()
            .find(|p| p.subject.name() == "ODOMETRY" && p.why.contains("were on the link"))
            .expect("vouch's poses");
        assert!(seen.why.contains("quality p50 60"), "{seen}");
    }

    #[test]
    fn rangefinder_present_missing_misoriented_or_foreign() {
        let down = MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270;
        let fwd = MavSensorOrientation::MAV_SENSOR_ROTATION_NONE;
        let vs = VouchSide::default();
        let mut o = copter(GOOD_COPTER);
        distance(&mut o, (1, 1), down);
        assert!(named(&check(&o, &vs), "DISTANCE_SENSOR").is_none());
        // configured down, nothing arrives
        let o = copter(GOOD_COPTER);
        let p = check(&o, &vs);
        let d = named(&p, "DISTANCE_SENSOR").expect("missing");
        assert_eq!((d.severity, &d.found), (Severity::Error, &Found::Missing));
        assert!(
            d.why.contains("RNGFND1_TYPE 8 with RNGFND1_ORIENT 25"),
            "{d}"
        );
        assert!(d.why.contains("SRn_EXTRA3"), "{d}");
        // only forward
        let mut o = copter(GOOD_COPTER);
        distance(&mut o, (1, 1), fwd);
        let p = check(&o, &vs);
        let d = named(&p, "DISTANCE_SENSOR").expect("orientation");
        assert!(d.why.contains("faces elsewhere"), "{d}");
        // from another component of the system: named, with the config fix
        let mut o = copter(GOOD_COPTER);
        distance(&mut o, (1, 158), down);
        let p = check(&o, &vs);
        let d = named(&p, "DISTANCE_SENSOR").expect("foreign");
        assert!(d.why.contains("rangefinder_component_id = 158"), "{d}");
        let trusted = VouchSide {
            rangefinder_component: Some(158),
            ..VouchSide::default()
        };
        assert!(named(&check(&o, &trusted), "DISTANCE_SENSOR").is_none());
        // nothing configured
        let o = copter(&with(GOOD_COPTER, &[("RNGFND1_TYPE", 0.0)]));
        let p = check(&o, &vs);
        let d = named(&p, "RNGFND1_TYPE").expect("none configured");
        assert!(d.why.contains("RNGFND1_ORIENT 25"), "{d}");
        // a serial sonar without a rangefinder port
        let o = autopilot(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_SUBMARINE,
            0x0401_0180,
            &with(
                GOOD_COPTER,
                &[
                    ("RNGFND1_TYPE", 23.0),
                    ("SERIAL1_PROTOCOL", 2.0),
                    ("SERIAL1_BAUD", 57.0),
                ],
            ),
        );
        let d = check(&o, &vs);
        let d = named(&d, "DISTANCE_SENSOR").expect("sonar");
        assert!(d.why.contains("no SERIALn_PROTOCOL is 9"), "{d}");
    }

    #[test]
    fn no_autopilot_unknown_family_and_no_parameters() {
        let vs = VouchSide {
            source: "udpin:0.0.0.0:14550".into(),
            ..VouchSide::default()
        };
        let p = check(&Observations::default(), &vs);
        assert_eq!(p.len(), 1);
        assert!(p[0]
            .why
            .contains("no HEARTBEAT from an autopilot on udpin:0.0.0.0:14550"));
        assert_eq!(p[0].severity, Severity::Error);
        let o = autopilot(
            MavAutopilot::MAV_AUTOPILOT_GENERIC,
            MavType::MAV_TYPE_QUADROTOR,
            0,
            &[],
        );
        let p = check(&o, &vs);
        assert!(named(&p, "HEARTBEAT").is_some_and(|p| p.why.contains("skipped")));
        assert!(named(&p, "VISO_TYPE").is_none());
        let o = copter(&[]);
        let p = check(&o, &vs);
        let s = named(&p, "parameters").expect("no parameters");
        assert!(s.why.starts_with("parameters not in the log"), "{s}");
        assert!(s.why.contains("VISO_TYPE"), "{s}");
        // no parameter value is invented
        assert!(named(&p, "VISO_TYPE").is_none());
    }

    #[test]
    fn px4_ev_ctrl_bits_delay_and_old_aid_mask() {
        let px4 = |params: &[(&str, f32)]| {
            autopilot(
                MavAutopilot::MAV_AUTOPILOT_PX4,
                MavType::MAV_TYPE_QUADROTOR,
                0x010F_00FF,
                params,
            )
        };
        let good: &[(&str, f32)] = &[
            ("EKF2_EV_CTRL", 1.0),
            ("EKF2_EV_DELAY", 10.0),
            ("EKF2_EV_NOISE_MD", 0.0),
            ("EKF2_EVP_NOISE", 0.1),
            ("EKF2_EV_QMIN", 0.0),
            ("EKF2_HGT_REF", 0.0),
            ("EKF2_GPS_CTRL", 0.0),
        ];
        let mut o = px4(good);
        distance(
            &mut o,
            (1, 1),
            MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        );
        assert!(errors(&check(&o, &VouchSide::default())).is_empty());
        let p = check(
            &px4(&with(good, &[("EKF2_EV_CTRL", 0.0)])),
            &VouchSide::default(),
        );
        let e = named(&p, "EKF2_EV_CTRL").expect("ev_ctrl");
        assert_eq!(e.severity, Severity::Error);
        assert!(e.why.contains("not fused"), "{e}");
        let p = check(
            &px4(&with(good, &[("EKF2_EV_CTRL", 9.0)])),
            &VouchSide::default(),
        );
        let e = named(&p, "EKF2_EV_CTRL").expect("yaw");
        assert_eq!(e.severity, Severity::Warning);
        assert!(e.why.contains("own yaw back"), "{e}");
        // with TIMESYNC from PX4 the wanted delay is 0
        let mut o = px4(&with(good, &[("EKF2_EV_DELAY", 50.0)]));
        o.add(5, &h(1, 1), &MavMessage::TIMESYNC(TIMESYNC_DATA::default()));
        let p = check(&o, &VouchSide::default());
        assert_eq!(
            named(&p, "EKF2_EV_DELAY").map(|p| p.wanted.as_str()),
            Some("0")
        );
        // PX4 1.13: EKF2_AID_MASK without bit 3
        let old = autopilot(
            MavAutopilot::MAV_AUTOPILOT_PX4,
            MavType::MAV_TYPE_QUADROTOR,
            0x010D_00FF,
            &[("EKF2_AID_MASK", 1.0)],
        );
        let p = check(&old, &VouchSide::default());
        let e = named(&p, "EKF2_AID_MASK").expect("aid mask");
        assert_eq!(e.severity, Severity::Error);
        assert!(e.why.contains("bit 3"), "{e}");
    }

    #[test]
    fn baud_codes() {
        assert_eq!(baud_of_code(921.0), Some(921_600));
        assert_eq!(baud_of_code(57.0), Some(57_600));
        assert_eq!(baud_of_code(1_000_000.0), Some(1_000_000));
        assert_eq!(baud_of_code(3.0), None);
        let o = copter(&with(
            GOOD_COPTER,
            &[
                ("SERIAL1_PROTOCOL", 2.0),
                ("SERIAL1_BAUD", 57.0),
                ("SERIAL2_PROTOCOL", 1.0),
                ("SERIAL2_BAUD", 921.0),
            ],
        ));
        let vs = VouchSide {
            serial_baud: Some(921_600),
            ..VouchSide::default()
        };
        let p = check(&o, &vs);
        let s = named(&p, "SERIAL2_PROTOCOL").expect("port");
        assert_eq!(s.severity, Severity::Warning);
        assert!(s.why.contains("MAVLink 1 cannot carry ODOMETRY"), "{s}");
    }
}
