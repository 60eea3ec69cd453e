//! The focal length from a sequence over a flat floor (self-calibration).
//!
//! A camera rigidly mounted on a vehicle that moves on (or at a constant height above) a flat
//! floor sees the floor move rigidly: back-projected onto the plane n·X = 1 of the camera frame,
//! the floor points of two frames differ by a rotation about n and a translation in the plane.
//! With a wrong focal length f or a wrong normal n the back-projected motion is not rigid —
//! except in one case: a straight drive does not tell f from the camera's tilt (with
//! K' = K·diag(s, s, 1) the homography K(I + t nᵀ)K⁻¹ is K'(I + t' n'ᵀ)K'⁻¹ with t' = S t,
//! n' ∝ S⁻¹ n and t'·n' = t·n = 0: again a rigid motion in a plane). A turn tells them apart:
//! its rotation is about the floor normal, far from the optical axis of a forward or oblique
//! camera, and S R S⁻¹ is not a rotation unless R turns about the optical axis.
//!
//! The estimate: (ln f, n) minimising the pixel transfer residuals of every pair, each pair's
//! planar motion (φ, tx, ty) fitted inside (variable projection: Gauss–Newton with the exact
//! Jacobian inside, Levenberg–Marquardt with a central-difference Jacobian outside), points
//! beyond 3 robust σ dropped once. Its uncertainty is stated two ways and the larger is used:
//! Type A from the residuals (σ²(JᵀJ)⁻¹ of the reduced problem: independent pixel errors), and
//! a delete-a-block jackknife over contiguous blocks of pairs (errors that persist over many
//! frames — lens distortion, a floor that is not flat, a vehicle that is not level — move the
//! estimate from block to block; the residuals cannot see them).

use super::forward::ImagePoint;
use nalgebra::{Matrix3, Vector3};

/// One pair's correspondences (inliers of the floor's homography), pixels, with each point's
/// transfer residual through the pair's own homography (8 dof: what any motion over any plane
/// leaves).
#[derive(Clone, Debug, Default)]
pub struct PairPx {
    pub src: Vec<ImagePoint>,
    pub dst: Vec<ImagePoint>,
    pub h_residual_px: Vec<f64>,
}

impl PairPx {
    /// The pair with its points' transfer residuals through `h` (src → dst).
    pub fn new(src: Vec<ImagePoint>, dst: Vec<ImagePoint>, h: &Matrix3<f64>) -> Self {
        let h_residual_px = src
            .iter()
            .zip(&dst)
            .map(|(a, b)| {
                let x = h * Vector3::new(a[0], a[1], 1.0);
                if x.z.abs() < 1e-12 {
                    f64::INFINITY
                } else {
                    (x.x / x.z - b[0]).hypot(x.y / x.z - b[1])
                }
            })
            .collect();
        Self {
            src,
            dst,
            h_residual_px,
        }
    }
}

/// A pair's points are used only where the ray meets the floor at least this far below the
/// horizon (n·r with r = K⁻¹x, z = 1): near the horizon a pixel is metres of floor.
const MIN_RAY_DOT: f64 = 0.05;
/// A pair with fewer usable points tells nothing.
const MIN_PAIR_POINTS: usize = 8;
/// At most this many points of a pair are used (evenly through its list): the focal length's
/// information is in the number of turning pairs more than in each pair's points, and the fit's
/// cost grows with them (a 195-pair pool sequence with up to 1000 tracks per pair: minutes).
const MAX_PAIR_POINTS: usize = 100;
/// A heading that varies by less than this over the pairs, degrees, and the focal length is not
/// observable (a straight drive does not separate it from the tilt).
pub const MIN_TURNED_DEG: f64 = 10.0;
/// The floor's motion is taken as rigid when its fit leaves at most this times the RMS
/// residual of each pair's own homography on the same points. Where it is rigid the ratio is
/// √((2N − 3P)/(2N − 8P)) ≈ 1.0–1.05 for N points in P pairs (fewer unknowns, the same
/// noise); beyond 1.5 the motion has at least as much again that the model does not have (a
/// vehicle pitching or rolling, a floor that is not flat, lens distortion), which moves f
/// systematically, by more than its stated u.
pub const MAX_RIGIDITY_RATIO: f64 = 1.5;
/// Contiguous blocks of the jackknife.
const JACKKNIFE_BLOCKS: usize = 10;

/// What [`estimate_focal`] found.
#[derive(Clone, Debug)]
pub struct FocalFit {
    pub focal_px: f64,
    /// The floor normal (unit, camera frame, pointing at the floor) fitted with it.
    pub normal_cam: Vector3<f64>,
    /// Relative standard uncertainty from the residuals (independent pixel errors).
    pub u_rel_residuals: f64,
    /// Relative standard uncertainty from the delete-a-block jackknife (a block whose absence
    /// leaves the focal length unobservable makes [`estimate_focal`] refuse instead).
    pub u_rel_jackknife: f64,
    /// The stated relative standard uncertainty: the larger of the two, with the principal
    /// point's part added in quadrature.
    pub u_rel: f64,
    /// RMS transfer residual at the solution, px.
    pub rms_px: f64,
    /// The same points' RMS transfer residual through each pair's own homography, px: where
    /// the rigid floor motion fits, about the same as `rms_px`.
    pub homography_rms_px: f64,
    /// Relative change of the focal length per `u_pp_px` of principal point error (x and y
    /// added in quadrature; part of `u_rel`).
    pub u_rel_principal: f64,
    pub pairs: usize,
    pub points: usize,
    /// Σ|φ| over the pairs, degrees: how much the sequence turned.
    pub turned_deg: f64,
}

impl FocalFit {
    /// Why the fit is not to be used: the floor's motion is not rigid enough for it
    /// ([`MAX_RIGIDITY_RATIO`]); `None` when it is.
    pub fn not_rigid(&self) -> Option<String> {
        let ratio = self.rms_px / self.homography_rms_px;
        // a NaN ratio (no homography residuals) is not rigid either
        (ratio.is_nan() || ratio > MAX_RIGIDITY_RATIO).then(|| {
            format!(
                "the floor's motion is not rigid: {:.2} px RMS against {:.2} px for each pair's own homography ({ratio:.1}×, more than {MAX_RIGIDITY_RATIO}×): the vehicle pitches or rolls, the floor is not flat, or the lens distorts",
                self.rms_px, self.homography_rms_px
            )
        })
    }
}

#[derive(Clone, Copy)]
struct Camera {
    f: f64,
    cx: f64,
    cy: f64,
    n: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
}

/// An orthonormal basis of the plane ⟂ `n` (continuous near a floor normal of a forward or
/// oblique camera, whose x component is small).
fn basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = (a - n * n.dot(&a)).normalize();
    (e1, n.cross(&e1))
}

impl Camera {
    fn new(f: f64, cx: f64, cy: f64, n: Vector3<f64>) -> Self {
        let n = n.normalize();
        let (e1, e2) = basis(&n);
        Self {
            f,
            cx,
            cy,
            n,
            e1,
            e2,
        }
    }
    fn ray(&self, p: &ImagePoint) -> Vector3<f64> {
        Vector3::new((p[0] - self.cx) / self.f, (p[1] - self.cy) / self.f, 1.0)
    }
    /// The floor point (plane coordinates) a pixel sees.
    fn back(&self, p: &ImagePoint) -> Option<[f64; 2]> {
        let r = self.ray(p);
        let s = self.n.dot(&r);
        (s >= MIN_RAY_DOT * 0.5).then(|| {
            let x = r / s;
            [self.e1.dot(&x), self.e2.dot(&x)]
        })
    }
    /// The pixel of a floor point and its derivative by the plane coordinates.
    fn project(&self, q: [f64; 2]) -> Option<([f64; 2], [[f64; 2]; 2])> {
        let x = self.n + self.e1 * q[0] + self.e2 * q[1];
        if x.z < 1e-6 {
            return None;
        }
        let iz = 1.0 / x.z;
        let px = [self.f * x.x * iz + self.cx, self.f * x.y * iz + self.cy];
        // d(u, v)/dX, then by q: columns e1, e2
        let du = Vector3::new(self.f * iz, 0.0, -self.f * x.x * iz * iz);
        let dv = Vector3::new(0.0, self.f * iz, -self.f * x.y * iz * iz);
        Some((
            px,
            [
                [du.dot(&self.e1), du.dot(&self.e2)],
                [dv.dot(&self.e1), dv.dot(&self.e2)],
            ],
        ))
    }
}

/// The indices of a pair's kept points whose rays meet the floor well below the horizon in both
/// frames, at the current camera.
fn usable(cam: &Camera, pair: &PairPx, keep: &[bool]) -> Vec<usize> {
    let ok = |p: &ImagePoint| cam.n.dot(&cam.ray(p)) >= MIN_RAY_DOT;
    (0..pair.src.len().min(pair.dst.len()))
        .filter(|&i| keep.get(i).copied().unwrap_or(false) && ok(&pair.src[i]) && ok(&pair.dst[i]))
        .collect()
}

/// The earlier frame's floor points and the later frame's pixels of the points `idx`.
fn points(cam: &Camera, pair: &PairPx, idx: &[usize]) -> Option<(Vec<[f64; 2]>, Vec<ImagePoint>)> {
    let q = idx
        .iter()
        .map(|&i| cam.back(&pair.src[i]))
        .collect::<Option<Vec<_>>>()?;
    Some((q, idx.iter().map(|&i| pair.dst[i]).collect()))
}

/// The rigid motion (φ, tx, ty) that maps the earlier floor points onto the later frame's
/// pixels, and its residuals (u, v interleaved); `None` when the fit breaks down.
fn fit_pair(cam: &Camera, q: &[[f64; 2]], d: &[ImagePoint]) -> Option<([f64; 3], Vec<f64>)> {
    // start: Kabsch between the two frames' floor points
    let qd = d.iter().map(|p| cam.back(p)).collect::<Option<Vec<_>>>()?;
    if q.len() < MIN_PAIR_POINTS {
        return None;
    }
    let n = q.len() as f64;
    let mean = |v: &[[f64; 2]]| {
        let s = v.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / n, s[1] / n]
    };
    let (ma, mb) = (mean(q), mean(&qd));
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (a, b) in q.iter().zip(&qd) {
        let (ax, ay, bx, by) = (a[0] - ma[0], a[1] - ma[1], b[0] - mb[0], b[1] - mb[1]);
        sxx += ax * bx + ay * by;
        sxy += ax * by - ay * bx;
    }
    let phi0 = sxy.atan2(sxx);
    let (c, s) = (phi0.cos(), phi0.sin());
    let mut x = [
        phi0,
        mb[0] - (c * ma[0] - s * ma[1]),
        mb[1] - (s * ma[0] + c * ma[1]),
    ];
    let mut res = vec![0.0; 2 * q.len()];
    // residuals (and the Jacobian) at x; after the last step or a converged one, at the solution
    let mut converged = false;
    for it in 0..8 {
        let (c, s) = (x[0].cos(), x[0].sin());
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jtr = Vector3::<f64>::zeros();
        for (k, (a, t)) in q.iter().zip(d).enumerate() {
            let qq = [c * a[0] - s * a[1] + x[1], s * a[0] + c * a[1] + x[2]];
            let (px, dq) = cam.project(qq)?;
            let r = [px[0] - t[0], px[1] - t[1]];
            res[2 * k] = r[0];
            res[2 * k + 1] = r[1];
            let dphi = [-s * a[0] - c * a[1], c * a[0] - s * a[1]];
            for (row, rr) in dq.iter().zip(r) {
                let j = Vector3::new(row[0] * dphi[0] + row[1] * dphi[1], row[0], row[1]);
                jtj += j * j.transpose();
                jtr += j * rr;
            }
        }
        if it == 7 || converged {
            break;
        }
        let step = jtj.try_inverse()? * jtr;
        for (xi, si) in x.iter_mut().zip(step.iter()) {
            *xi -= si;
        }
        converged = step.norm() < 1e-12;
    }
    res.iter().all(|r| r.is_finite()).then_some((x, res))
}

/// The working set: each pair's kept points (a mask over its correspondences).
struct Problem<'a> {
    pairs: Vec<&'a PairPx>,
    keep: Vec<Vec<bool>>,
    cx: f64,
    cy: f64,
}

/// Parameters: ln f and the normal's offset (a, b) along the basis of `n0`.
fn camera_at(p: &Problem, n0: &Vector3<f64>, theta: &[f64; 3]) -> Camera {
    let (e1, e2) = basis(n0);
    Camera::new(
        theta[0].exp(),
        p.cx,
        p.cy,
        n0 + e1 * theta[1] + e2 * theta[2],
    )
}

/// Every pair's residuals at one camera, concatenated in a fixed layout (`layout`: each pair's
/// point indices, chosen at the start of an outer step; a pair with too few is left out);
/// `None` when a pair breaks.
fn residuals(
    p: &Problem,
    cam: &Camera,
    layout: &[Vec<usize>],
    phis: Option<&mut Vec<f64>>,
) -> Option<Vec<f64>> {
    let mut out = Vec::new();
    let mut ph = Vec::new();
    for (pair, idx) in p.pairs.iter().zip(layout) {
        if idx.len() < MIN_PAIR_POINTS {
            continue;
        }
        let (q, d) = points(cam, pair, idx)?;
        let (x, r) = fit_pair(cam, &q, &d)?;
        ph.push(x[0]);
        out.extend(r);
    }
    if let Some(v) = phis {
        *v = ph;
    }
    Some(out)
}

struct Solved {
    n: Vector3<f64>,
    ln_f: f64,
    /// (JᵀJ)⁻¹ of the reduced problem.
    cov_unit: Matrix3<f64>,
    rss: f64,
    residuals: usize,
    pairs: usize,
    phis: Vec<f64>,
}

/// Levenberg–Marquardt over the parameters `free` of (ln f, a, b): all three, ln f alone (a
/// known normal) or the normal alone (a given focal length).
fn solve(p: &Problem, f0: f64, n0: Vector3<f64>, free: &[usize]) -> Option<Solved> {
    let dims = free.len();
    let mut n = n0.normalize();
    let mut ln_f = f0.ln();
    let mut lambda = 1e-3;
    let mut result = None;
    for _ in 0..40 {
        let cam = Camera::new(ln_f.exp(), p.cx, p.cy, n);
        let layout: Vec<Vec<usize>> = p
            .pairs
            .iter()
            .zip(&p.keep)
            .map(|(pair, keep)| usable(&cam, pair, keep))
            .collect();
        let mut phis = Vec::new();
        let r0 = residuals(p, &cam, &layout, Some(&mut phis))?;
        let rss0: f64 = r0.iter().map(|r| r * r).sum();
        // central differences of the reduced residuals
        let h = [1e-5, 1e-5, 1e-5];
        let mut jac: Vec<Vec<f64>> = Vec::with_capacity(dims);
        for &k in free {
            let mut tp = [ln_f, 0.0, 0.0];
            let mut tm = tp;
            tp[k] += h[k];
            tm[k] -= h[k];
            let rp = residuals(p, &camera_at(p, &n, &tp), &layout, None)?;
            let rm = residuals(p, &camera_at(p, &n, &tm), &layout, None)?;
            jac.push(
                rp.iter()
                    .zip(&rm)
                    .map(|(a, b)| (a - b) / (2.0 * h[k]))
                    .collect(),
            );
        }
        let mut jtj = Matrix3::<f64>::identity();
        let mut jtr = Vector3::<f64>::zeros();
        for a in 0..dims {
            for b in 0..dims {
                jtj[(a, b)] = jac[a].iter().zip(&jac[b]).map(|(x, y)| x * y).sum();
            }
            jtr[a] = jac[a].iter().zip(&r0).map(|(x, y)| x * y).sum();
        }
        let pairs = layout.iter().filter(|l| l.len() >= MIN_PAIR_POINTS).count();
        let Some(cov_unit) = jtj.try_inverse() else {
            return result;
        };
        result = Some(Solved {
            n,
            ln_f,
            cov_unit,
            rss: rss0,
            residuals: r0.len(),
            pairs,
            phis,
        });
        // a damped step; shrink until the cost falls
        let mut accepted = false;
        for _ in 0..10 {
            let mut damped = jtj;
            for a in 0..dims {
                damped[(a, a)] *= 1.0 + lambda;
            }
            let Some(inv) = damped.try_inverse() else {
                return result;
            };
            let step = inv * jtr;
            let mut t = [ln_f, 0.0, 0.0];
            for (a, &k) in free.iter().enumerate() {
                t[k] -= step[a];
            }
            let cam1 = camera_at(p, &n, &t);
            let better = residuals(p, &cam1, &layout, None)
                .map(|r| r.iter().map(|v| v * v).sum::<f64>())
                .is_some_and(|rss| rss < rss0);
            if better {
                ln_f = t[0];
                n = cam1.n;
                lambda = (lambda * 0.3).max(1e-9);
                accepted = true;
                if step.norm() < 1e-9 {
                    return result;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            return result;
        }
    }
    result
}

/// The focal length (and floor normal) that make the floor's motion rigid in every pair, from
/// a starting focal length `f0` and normal `n0` (unit, camera frame). With `fix_normal` the
/// normal is taken as known and only f is fitted. The principal point (`cx`, `cy`) is taken
/// as given with standard uncertainty `u_pp_px` per axis, whose effect on f is part of u.
///
/// # Errors
/// Why the focal length is not observable from these pairs (too few, too little turning, the
/// fit breaks down).
pub fn estimate_focal(
    pairs: &[PairPx],
    cx: f64,
    cy: f64,
    f0: f64,
    n0: Vector3<f64>,
    fix_normal: bool,
    u_pp_px: f64,
) -> Result<FocalFit, String> {
    if !(f0.is_finite() && f0 > 0.0 && n0.iter().all(|v| v.is_finite()) && n0.norm() > 0.0) {
        return Err("no starting focal length or floor normal".into());
    }
    let mut prob = Problem {
        pairs: pairs.iter().collect(),
        keep: pairs
            .iter()
            .map(|p| {
                let every = p.src.len().div_ceil(MAX_PAIR_POINTS).max(1);
                (0..p.src.len()).map(|i| i % every == 0).collect()
            })
            .collect(),
        cx,
        cy,
    };
    let free: &[usize] = if fix_normal { &[0] } else { &[0, 1, 2] };
    let start = Camera::new(f0, cx, cy, n0);
    let with_points = prob
        .pairs
        .iter()
        .zip(&prob.keep)
        .filter(|(pair, keep)| usable(&start, pair, keep).len() >= MIN_PAIR_POINTS)
        .count();
    if with_points < 3 {
        return Err(format!(
            "{with_points} of {} pair(s) have {MIN_PAIR_POINTS} or more floor points below the horizon: too few for the focal length",
            pairs.len()
        ));
    }
    let first = solve(&prob, f0, n0, free).ok_or("the floor-rigidity fit does not converge")?;
    // drop the points beyond 3 robust σ once, then solve again
    let cam = Camera::new(first.ln_f.exp(), cx, cy, first.n);
    let mut norms = Vec::new();
    let mut per_pair = Vec::with_capacity(prob.pairs.len());
    for (pair, keep) in prob.pairs.iter().zip(&prob.keep) {
        let mut v = vec![f64::NAN; pair.src.len()];
        let idx = usable(&cam, pair, keep);
        if idx.len() >= MIN_PAIR_POINTS {
            if let Some((_, r)) = points(&cam, pair, &idx).and_then(|(q, d)| fit_pair(&cam, &q, &d))
            {
                for (k, &i) in idx.iter().enumerate() {
                    v[i] = r[2 * k].hypot(r[2 * k + 1]);
                    norms.push(v[i]);
                }
            }
        }
        per_pair.push(v);
    }
    if norms.is_empty() {
        return Err("no pair has enough floor points below the horizon".into());
    }
    let med = median(&mut norms.clone());
    let mut dev: Vec<f64> = norms.iter().map(|v| (v - med).abs()).collect();
    let cut = med + 3.0 * 1.4826 * median(&mut dev).max(1e-6);
    for (keep, v) in prob.keep.iter_mut().zip(&per_pair) {
        for (k, r) in keep.iter_mut().zip(v) {
            *k = *k && r.is_finite() && *r <= cut;
        }
    }
    let s = solve(&prob, first.ln_f.exp(), first.n, free)
        .ok_or("the floor-rigidity fit does not converge")?;
    let turned_deg: f64 = s.phis.iter().map(|p| p.abs().to_degrees()).sum();
    if s.pairs < 3 {
        return Err(format!(
            "{} pair(s) with floor points after the fit: too few for the focal length",
            s.pairs
        ));
    }
    let range = heading_range_deg(&s.phis);
    if range < MIN_TURNED_DEG {
        return Err(format!(
            "the heading varies by {range:.1}° over the sequence (< {MIN_TURNED_DEG}°): a straight drive does not tell the focal length from the camera's tilt"
        ));
    }
    let dof = s.residuals as f64 - 3.0 * s.pairs as f64 - if fix_normal { 1.0 } else { 3.0 };
    if dof <= 0.0 {
        return Err("fewer residuals than unknowns".into());
    }
    let sigma2 = s.rss / dof;
    let u_res = (sigma2 * s.cov_unit[(0, 0)]).max(0.0).sqrt();
    // delete-a-block jackknife over contiguous blocks of pairs (those the final fit used)
    let cam = Camera::new(s.ln_f.exp(), cx, cy, s.n);
    let used: Vec<usize> = (0..prob.pairs.len())
        .filter(|&i| usable(&cam, prob.pairs[i], &prob.keep[i]).len() >= MIN_PAIR_POINTS)
        .collect();
    let blocks = JACKKNIFE_BLOCKS.min(used.len() / 3);
    let u_jk = if blocks >= 2 {
        let mut est = Vec::with_capacity(blocks);
        for b in 0..blocks {
            let (lo, hi) = (b * used.len() / blocks, (b + 1) * used.len() / blocks);
            let mut sub = Problem {
                pairs: prob.pairs.clone(),
                keep: prob.keep.clone(),
                cx,
                cy,
            };
            for &i in &used[lo..hi] {
                sub.keep[i].iter_mut().for_each(|k| *k = false);
            }
            match solve(&sub, s.ln_f.exp(), s.n, free) {
                // a block whose absence leaves too little turning: its estimate is not one
                Some(j) if heading_range_deg(&j.phis) >= MIN_TURNED_DEG => est.push(j.ln_f),
                _ => {
                    est.clear();
                    break;
                }
            }
        }
        if est.len() == blocks {
            let m = est.iter().sum::<f64>() / blocks as f64;
            let ss: f64 = est.iter().map(|e| (e - m) * (e - m)).sum();
            ((blocks as f64 - 1.0) / blocks as f64 * ss).sqrt()
        } else {
            f64::INFINITY
        }
    } else {
        f64::INFINITY
    };
    // the principal point's part: the fit again with it moved by u_pp in x, then in y
    let moved = |dx: f64, dy: f64| {
        let sub = Problem {
            pairs: prob.pairs.clone(),
            keep: prob.keep.clone(),
            cx: cx + dx,
            cy: cy + dy,
        };
        solve(&sub, s.ln_f.exp(), s.n, free).map_or(f64::INFINITY, |m| m.ln_f - s.ln_f)
    };
    let u_pp = if u_pp_px > 0.0 {
        moved(u_pp_px, 0.0).hypot(moved(0.0, u_pp_px))
    } else {
        0.0
    };
    if !u_jk.is_finite() {
        return Err(format!(
            "the estimate rests on too few pairs: with one of {} contiguous blocks of pairs left out, the fit fails or the heading varies by less than {MIN_TURNED_DEG}° (a jackknife needs every block's estimate)",
            blocks.max(1)
        ));
    }
    if !u_pp.is_finite() {
        return Err(format!(
            "the fit fails with the principal point moved by its u ({u_pp_px:.1} px)"
        ));
    }
    // the same points (at the final camera, as for the jackknife) through each pair's own homography
    let (mut h_ss, mut h_n) = (0.0, 0usize);
    for (pair, keep) in prob.pairs.iter().zip(&prob.keep) {
        let idx = usable(&cam, pair, keep);
        if idx.len() >= MIN_PAIR_POINTS {
            for i in idx {
                if let Some(r) = pair.h_residual_px.get(i).filter(|r| r.is_finite()) {
                    h_ss += r * r;
                    h_n += 1;
                }
            }
        }
    }
    let points = s.residuals / 2;
    Ok(FocalFit {
        homography_rms_px: if h_n > 0 {
            (h_ss / h_n as f64).sqrt()
        } else {
            f64::NAN
        },
        u_rel_principal: u_pp,
        focal_px: s.ln_f.exp(),
        normal_cam: s.n,
        u_rel_residuals: u_res,
        u_rel_jackknife: u_jk,
        u_rel: u_res.max(u_jk).hypot(u_pp),
        rms_px: (s.rss / points.max(1) as f64).sqrt(),
        pairs: s.pairs,
        points,
        turned_deg,
    })
}

/// The range of the heading integrated over the pairs' rotations, degrees: what a straight
/// drive's noise does not add up to (Σ|φ| would).
fn heading_range_deg(phis: &[f64]) -> f64 {
    let (mut h, mut lo, mut hi) = (0.0f64, 0.0f64, 0.0f64);
    for p in phis {
        h += p;
        lo = lo.min(h);
        hi = hi.max(h);
    }
    (hi - lo).to_degrees()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A crawler's camera 0.4 m above a floor, tilted `tilt_deg` down, driving `path` (x east,
    /// y north, heading; metres, radians): each pair's floor points seen in both frames, with
    /// Gaussian pixel noise of σ `noise_px`.
    fn synthetic(
        f: f64,
        tilt_deg: f64,
        path: &[(f64, f64, f64)],
        noise_px: f64,
        seed: u64,
    ) -> Vec<PairPx> {
        let (w, h) = (640.0, 480.0);
        let (cx, cy) = (w / 2.0, h / 2.0);
        let height = 0.4;
        let t = tilt_deg.to_radians();
        // world: x east, y north, z up; camera: x right, y down, z forward (along heading)
        let cam_in_body = |heading: f64| {
            // body: forward = (sin h, cos h, 0), right = (cos h, −sin h, 0), up = z
            let fwd = Vector3::new(heading.sin(), heading.cos(), 0.0);
            let right = Vector3::new(heading.cos(), -heading.sin(), 0.0);
            let up = Vector3::z();
            let z = fwd * t.cos() - up * t.sin();
            let y = -(up * t.cos() + fwd * t.sin());
            Matrix3::from_columns(&[right, y, z]) // camera → world
        };
        let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut uni = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut gauss = move || {
            let (a, b) = (uni().max(1e-12), uni());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let project = |pt: &Vector3<f64>, pos: &Vector3<f64>, r: &Matrix3<f64>| {
            let c = r.transpose() * (pt - pos);
            (c.z > 0.05).then(|| [f * c.x / c.z + cx, f * c.y / c.z + cy])
        };
        let mut out = Vec::new();
        for w2 in path.windows(2) {
            let (a, b) = (w2[0], w2[1]);
            let (pa, pb) = (
                Vector3::new(a.0, a.1, height),
                Vector3::new(b.0, b.1, height),
            );
            let (ra, rb) = (cam_in_body(a.2), cam_in_body(b.2));
            // the floor's true homography a → b: K (R + t nᵀ / d) K⁻¹ in camera a's frame
            let r_ba = rb.transpose() * ra;
            let t_ba = rb.transpose() * (pa - pb);
            let n_a = ra.transpose() * Vector3::new(0.0, 0.0, -1.0);
            let kk = Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0);
            let k_inv = kk.try_inverse().expect("K");
            let hom = kk * (r_ba + t_ba * n_a.transpose() / height) * k_inv;
            let (mut src, mut dst) = (Vec::new(), Vec::new());
            for _ in 0..300 {
                // a pixel of the earlier frame, below the horizon, to the floor
                let (u, v) = (uni() * w, h * 0.25 + uni() * h * 0.75);
                let ray = ra * Vector3::new((u - cx) / f, (v - cy) / f, 1.0);
                if ray.z >= -1e-3 {
                    continue;
                }
                let pt = pa + ray * (-height / ray.z);
                if let (Some(s), Some(d)) = (project(&pt, &pa, &ra), project(&pt, &pb, &rb)) {
                    if (0.0..w).contains(&d[0]) && (0.0..h).contains(&d[1]) {
                        src.push([s[0] + noise_px * gauss(), s[1] + noise_px * gauss()]);
                        dst.push([d[0] + noise_px * gauss(), d[1] + noise_px * gauss()]);
                    }
                }
            }
            out.push(PairPx::new(src, dst, &hom));
        }
        out
    }

    fn tilt_normal(tilt_deg: f64) -> Vector3<f64> {
        let t = tilt_deg.to_radians();
        Vector3::new(0.0, t.cos(), t.sin())
    }

    /// 20 steps of 3 cm north, a 90° turn on the spot in 10 steps (the camera 0.1 m ahead of
    /// the turn's axis), 20 steps east.
    fn drive_and_turn(turn: bool) -> Vec<(f64, f64, f64)> {
        let mut p = Vec::new();
        let arm = 0.1;
        for i in 0..=20 {
            p.push((0.0, 0.03 * f64::from(i), 0.0));
        }
        let (x0, y0) = (0.0, 0.6 - arm);
        let turn_deg = if turn { 90.0 } else { 0.0 };
        let mut heading: f64 = 0.0;
        for i in 1..=10 {
            heading = (turn_deg * f64::from(i) / 10.0).to_radians();
            p.push((x0 + arm * heading.sin(), y0 + arm * heading.cos(), heading));
        }
        let (x1, y1) = (x0 + arm * heading.sin(), y0 + arm * heading.cos());
        for i in 1..=20 {
            let d = 0.03 * f64::from(i);
            p.push((x1 + d * heading.sin(), y1 + d * heading.cos(), heading));
        }
        p
    }

    #[test]
    fn a_turn_gives_the_focal_length_from_a_wrong_start() {
        let f = 554.0;
        let pairs = synthetic(f, 45.0, &drive_and_turn(true), 0.3, 1);
        // a nominal camera 20 % off and a tilt 5° off
        let fit = estimate_focal(&pairs, 320.0, 240.0, f * 1.2, tilt_normal(40.0), false, 2.0)
            .expect("observable");
        let err = fit.focal_px / f - 1.0;
        assert!(err.abs() < 0.01, "{fit:?}");
        assert!(err.abs() < 3.0 * fit.u_rel, "{err} vs u {:?}", fit);
        assert!(fit.u_rel < 0.02, "{fit:?}");
        assert!(fit.normal_cam.angle(&tilt_normal(45.0)).to_degrees() < 1.0);
        assert!((fit.turned_deg - 90.0).abs() < 5.0, "{}", fit.turned_deg);
        // both frames σ 0.3 px per axis: the transfer residual per point is √(2·2)·0.3 px RMS
        assert!((fit.rms_px - 0.6).abs() < 0.1, "{}", fit.rms_px);
        // the true homography leaves the noise of both frames too: about the same
        assert!(
            (fit.homography_rms_px / fit.rms_px - 1.0).abs() < 0.1,
            "{fit:?}"
        );
        assert!(fit.not_rigid().is_none());
        // 2 px of principal point error moves f by a fraction of a per cent
        assert!(
            fit.u_rel_principal > 0.0 && fit.u_rel_principal < 0.01,
            "{fit:?}"
        );
    }

    #[test]
    fn a_straight_drive_does_not_give_it() {
        let pairs = synthetic(554.0, 45.0, &drive_and_turn(false), 0.3, 2);
        let e = estimate_focal(&pairs, 320.0, 240.0, 600.0, tilt_normal(45.0), false, 2.0)
            .expect_err("not observable");
        assert!(e.contains("straight drive"), "{e}");
    }

    /// The residual-based uncertainty is honest where the pixel errors are independent: over
    /// 40 noisy sequences the error is within 2 u for about 95 % of them.
    #[test]
    fn the_stated_uncertainty_covers_the_error() {
        let f = 554.0;
        let path = drive_and_turn(true);
        let mut within = 0;
        let runs = 40;
        for seed in 0..runs {
            let pairs = synthetic(f, 45.0, &path, 0.5, 100 + seed);
            let fit = estimate_focal(
                &pairs,
                320.0,
                240.0,
                f * 0.85,
                tilt_normal(50.0),
                false,
                0.0,
            )
            .expect("observable");
            let z = (fit.focal_px / f - 1.0) / fit.u_rel_residuals;
            if z.abs() <= 2.0 {
                within += 1;
            }
        }
        let frac = f64::from(within) / f64::from(runs as u32);
        // 95 % expected; 40 draws: the binomial's 99 % band reaches down to 0.83
        assert!(frac >= 0.83, "{within} of {runs}");
    }

    #[test]
    fn bad_starts_are_refused() {
        assert!(estimate_focal(&[], 320.0, 240.0, f64::NAN, Vector3::y(), false, 1.0).is_err());
        assert!(estimate_focal(&[], 320.0, 240.0, 500.0, Vector3::zeros(), false, 1.0).is_err());
        let e =
            estimate_focal(&[], 320.0, 240.0, 500.0, Vector3::y(), false, 1.0).expect_err("none");
        assert!(!e.is_empty());
    }
}
