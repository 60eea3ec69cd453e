//! PNG plots drawn with OpenCV (no font files needed): the top-down track with k·σ ellipses, and
//! the north and east errors against time inside their ±k·σ bands (thesis Figures 2.11, 2.15).

use super::record::Epoch;
use opencv::core::{Mat, Point, Scalar, Size, Vector, CV_8UC3};
use opencv::imgcodecs;
use opencv::imgproc::{self, LINE_AA};
use opencv::prelude::*;

const BLACK: (f64, f64, f64) = (0.0, 0.0, 0.0);
const BLUE: (f64, f64, f64) = (200.0, 80.0, 20.0);
const LIGHT: (f64, f64, f64) = (245.0, 215.0, 190.0);
const GREY: (f64, f64, f64) = (200.0, 200.0, 200.0);
const RED: (f64, f64, f64) = (40.0, 40.0, 210.0);
/// The k·σ ellipses (BGR orange): visible on white, apart from the blue estimate.
const ORANGE: (f64, f64, f64) = (0.0, 120.0, 240.0);

fn c(v: (f64, f64, f64)) -> Scalar {
    Scalar::new(v.0, v.1, v.2, 0.0)
}

/// One line of text in the plots' font (Hershey simplex, 1 px stroke).
fn text(img: &mut Mat, s: &str, at: Point, scale: f64, colour: Scalar) -> opencv::Result<()> {
    imgproc::put_text(
        img,
        s,
        at,
        imgproc::FONT_HERSHEY_SIMPLEX,
        scale,
        colour,
        1,
        LINE_AA,
        false,
    )
}

/// The width and height of `s` in the plots' font at `scale`, px.
fn text_size(s: &str, scale: f64) -> (i32, i32) {
    let mut base = 0;
    imgproc::get_text_size(s, imgproc::FONT_HERSHEY_SIMPLEX, scale, 1, &mut base)
        .map_or((8 * s.len() as i32, 12), |z| (z.width, z.height))
}

/// `s` turned a quarter anticlockwise (read bottom to top), centred vertically on `centre_y`,
/// its left edge at `x` (a y-axis label).
fn vertical_text(img: &mut Mat, s: &str, x: i32, centre_y: i32, scale: f64) -> opencv::Result<()> {
    let (w, h) = text_size(s, scale);
    let (w, h) = (w + 4, h + 8);
    let mut strip = Mat::new_size_with_default(Size::new(w, h), CV_8UC3, Scalar::all(255.0))?;
    text(&mut strip, s, Point::new(2, h - 5), scale, c(BLACK))?;
    let mut turned = Mat::default();
    opencv::core::rotate(
        &strip,
        &mut turned,
        opencv::core::ROTATE_90_COUNTERCLOCKWISE,
    )?;
    let y = (centre_y - w / 2).max(0);
    let (iw, ih) = (img.cols(), img.rows());
    if x < 0 || x + h > iw || y + w > ih {
        return Ok(());
    }
    let mut roi = Mat::roi_mut(img, opencv::core::Rect::new(x, y, h, w))?;
    turned.copy_to(&mut roi)
}

/// A tick label: `decimals` places, never "-0".
fn tick_label(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|ch| ch == '0' || ch == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// What a legend line shows.
#[derive(Clone, Copy)]
enum Key {
    Line(i32),
    Dot,
    Cross,
    Fill,
}

/// A legend box in the upper left (or right with `right`) corner of `ax`.
fn legend(
    img: &mut Mat,
    ax: &Axes,
    entries: &[(&str, (f64, f64, f64), Key)],
    right: bool,
) -> opencv::Result<()> {
    if entries.is_empty() {
        return Ok(());
    }
    let scale = 0.42;
    let tw = entries
        .iter()
        .map(|(s, _, _)| text_size(s, scale).0)
        .max()
        .unwrap_or(0);
    let (bw, bh) = (tw + 46, 18 * entries.len() as i32 + 8);
    let x = if right {
        ax.x0 + ax.w - bw - 8
    } else {
        ax.x0 + 8
    };
    let y = ax.y0 + 8;
    let r = opencv::core::Rect::new(x, y, bw, bh);
    imgproc::rectangle(img, r, Scalar::all(255.0), -1, imgproc::LINE_8, 0)?;
    imgproc::rectangle(img, r, c(GREY), 1, imgproc::LINE_8, 0)?;
    for (i, (name, col, key)) in entries.iter().enumerate() {
        let cy = y + 13 + 18 * i as i32;
        let (a, b) = (Point::new(x + 8, cy), Point::new(x + 32, cy));
        match key {
            Key::Line(t) => imgproc::line(img, a, b, c(*col), *t, LINE_AA, 0)?,
            Key::Dot => imgproc::circle(img, Point::new(x + 20, cy), 3, c(*col), -1, LINE_AA, 0)?,
            Key::Cross => {
                imgproc::line(
                    img,
                    Point::new(x + 16, cy - 4),
                    Point::new(x + 24, cy + 4),
                    c(*col),
                    2,
                    LINE_AA,
                    0,
                )?;
                imgproc::line(
                    img,
                    Point::new(x + 16, cy + 4),
                    Point::new(x + 24, cy - 4),
                    c(*col),
                    2,
                    LINE_AA,
                    0,
                )?;
            }
            Key::Fill => imgproc::rectangle(
                img,
                opencv::core::Rect::new(x + 8, cy - 5, 24, 10),
                c(*col),
                -1,
                imgproc::LINE_8,
                0,
            )?,
        }
        text(img, name, Point::new(x + 38, cy + 5), scale, c(BLACK))?;
    }
    Ok(())
}

/// A plotting rectangle with data limits.
pub(crate) struct Axes {
    pub(crate) x0: i32,
    pub(crate) y0: i32,
    pub(crate) w: i32,
    pub(crate) h: i32,
    pub(crate) xmin: f64,
    pub(crate) xmax: f64,
    pub(crate) ymin: f64,
    pub(crate) ymax: f64,
}

fn nice_step(range: f64) -> f64 {
    let raw = range / 5.0;
    let mag = 10f64.powf(raw.abs().max(1e-12).log10().floor());
    let n = raw / mag;
    mag * if n < 1.5 {
        1.0
    } else if n < 3.5 {
        2.0
    } else if n < 7.5 {
        5.0
    } else {
        10.0
    }
}

impl Axes {
    /// The 640×420 plot area at (100, 60) of the single-panel figures.
    fn standard(xmin: f64, xmax: f64, ymin: f64, ymax: f64) -> Self {
        Self {
            x0: 100,
            y0: 60,
            w: 640,
            h: 420,
            xmin,
            xmax,
            ymin,
            ymax,
        }
    }
    /// The 600×600 north-up, east-right track panel at (90, 70), equal scale on both axes,
    /// covering the north limits `n` and east limits `e`.
    fn track(n: (f64, f64), e: (f64, f64)) -> Self {
        let span = (n.1 - n.0).max(e.1 - e.0);
        let (mn, me) = ((n.0 + n.1) / 2.0, (e.0 + e.1) / 2.0);
        Self {
            x0: 90,
            y0: 70,
            w: 600,
            h: 600,
            xmin: me - span / 2.0,
            xmax: me + span / 2.0,
            ymin: mn - span / 2.0,
            ymax: mn + span / 2.0,
        }
    }
    /// Side panel `row` (0 upper, 1 lower) beside the track panel, x from 0 to `xmax`.
    fn side(row: usize, xmax: f64, ymin: f64, ymax: f64) -> Self {
        Self {
            x0: 830,
            y0: 70 + row as i32 * 345,
            w: 540,
            h: 260,
            xmin: 0.0,
            xmax,
            ymin,
            ymax,
        }
    }
    fn map(&self, x: f64, y: f64) -> Point {
        let px = f64::from(self.x0) + (x - self.xmin) / (self.xmax - self.xmin) * f64::from(self.w);
        let py = f64::from(self.y0 + self.h)
            - (y - self.ymin) / (self.ymax - self.ymin) * f64::from(self.h);
        Point::new(px.round() as i32, py.round() as i32)
    }
    fn frame(&self, img: &mut Mat, title: &str, xlabel: &str, ylabel: &str) -> opencv::Result<()> {
        self.frame_ticks(img, title, xlabel, ylabel, (true, true))
    }

    /// [`Self::frame`] with the numeric ticks of the x and/or y axis left out (categories).
    fn frame_ticks(
        &self,
        img: &mut Mat,
        title: &str,
        xlabel: &str,
        ylabel: &str,
        ticks: (bool, bool),
    ) -> opencv::Result<()> {
        let font = imgproc::FONT_HERSHEY_SIMPLEX;
        for (lo, hi, vertical) in [(self.xmin, self.xmax, true), (self.ymin, self.ymax, false)] {
            if (vertical && !ticks.0) || (!vertical && !ticks.1) {
                continue;
            }
            let step = nice_step(hi - lo);
            let mut v = (lo / step).ceil() * step;
            while v <= hi + 1e-9 {
                let decimals = if step >= 1.0 {
                    0
                } else {
                    (-step.log10()).ceil().clamp(1.0, 6.0) as usize
                };
                let txt = tick_label(v, decimals);
                let (tw, _) = text_size(&txt, 0.38);
                let (a, b, label_at) = if vertical {
                    let p = self.map(v, self.ymin);
                    (
                        Point::new(p.x, self.y0),
                        Point::new(p.x, self.y0 + self.h),
                        Point::new(p.x - tw / 2, self.y0 + self.h + 16),
                    )
                } else {
                    let p = self.map(self.xmin, v);
                    (
                        Point::new(self.x0, p.y),
                        Point::new(self.x0 + self.w, p.y),
                        Point::new(self.x0 - 6 - tw, p.y + 4),
                    )
                };
                imgproc::line(img, a, b, c(GREY), 1, LINE_AA, 0)?;
                imgproc::put_text(img, &txt, label_at, font, 0.38, c(BLACK), 1, LINE_AA, false)?;
                v += step;
            }
        }
        imgproc::rectangle(
            img,
            opencv::core::Rect::new(self.x0, self.y0, self.w, self.h),
            c(BLACK),
            1,
            imgproc::LINE_8,
            0,
        )?;
        text(img, title, Point::new(self.x0, self.y0 - 8), 0.5, c(BLACK))?;
        let (xw, _) = text_size(xlabel, 0.42);
        text(
            img,
            xlabel,
            Point::new(self.x0 + self.w / 2 - xw / 2, self.y0 + self.h + 36),
            0.42,
            c(BLACK),
        )?;
        vertical_text(
            img,
            ylabel,
            (self.x0 - 82).max(0),
            self.y0 + self.h / 2,
            0.42,
        )
    }
    fn polyline(
        &self,
        img: &mut Mat,
        pts: &[(f64, f64)],
        col: (f64, f64, f64),
        thick: i32,
    ) -> opencv::Result<()> {
        let v: Vector<Point> = pts.iter().map(|(x, y)| self.map(*x, *y)).collect();
        let mut all = Vector::<Vector<Point>>::new();
        all.push(v);
        imgproc::polylines(img, &all, false, c(col), thick, LINE_AA, 0)
    }
    fn band(&self, img: &mut Mat, t: &[f64], lo: &[f64], hi: &[f64]) -> opencv::Result<()> {
        let mut poly: Vector<Point> = t.iter().zip(hi).map(|(x, y)| self.map(*x, *y)).collect();
        for (x, y) in t.iter().zip(lo).rev() {
            poly.push(self.map(*x, *y));
        }
        let mut all = Vector::<Vector<Point>>::new();
        all.push(poly);
        imgproc::fill_poly(img, &all, c(LIGHT), LINE_AA, 0, Point::new(0, 0))
    }
}

/// The k-σ ellipse of the north/east covariance [var_n, cov_ne, var_e] around (n, e), as
/// (east, north) points for an east-right, north-up panel.
fn ellipse(n: f64, e: f64, cov: [f64; 3], k: f64) -> Vec<(f64, f64)> {
    let [a, b, cc] = cov;
    // eigen-decomposition of [[a, b], [b, cc]] (north, east)
    let tr = a + cc;
    let disc = ((a - cc).powi(2) / 4.0 + b * b).sqrt();
    let (l1, l2) = ((tr / 2.0 + disc).max(0.0), (tr / 2.0 - disc).max(0.0));
    let ang = 0.5 * (2.0 * b).atan2(a - cc); // angle of the major axis from north towards east
    let n_pts = 48;
    (0..=n_pts)
        .map(|i| {
            let t = std::f64::consts::TAU * f64::from(i) / f64::from(n_pts);
            let (u, v) = (k * l1.sqrt() * t.cos(), k * l2.sqrt() * t.sin());
            let dn = u * ang.cos() - v * ang.sin();
            let de = u * ang.sin() + v * ang.cos();
            (e + de, n + dn)
        })
        .collect()
}

fn limits(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(0.5);
    (lo - pad, hi + pad)
}

/// The names of a track figure's axes: the horizontal one (the epochs' second coordinate, east on
/// the ground) and the vertical one (the first, north).
#[derive(Clone, Copy, Debug)]
pub struct TrackAxes<'a> {
    pub horizontal: &'a str,
    pub vertical: &'a str,
}

impl TrackAxes<'static> {
    /// North up, east right.
    pub const NORTH_EAST: Self = Self {
        horizontal: "east",
        vertical: "north",
    };
}

/// Writes the trajectory figure to `path`; the error panels' x axis is the epochs' time in
/// seconds, labelled `time_label`.
///
/// # Errors
/// OpenCV drawing or writing errors.
pub fn trajectory_png(
    path: &std::path::Path,
    epochs: &[Epoch],
    k: f64,
    title: &str,
    time_label: &str,
    axes: TrackAxes,
) -> opencv::Result<()> {
    let mut img = Mat::new_size_with_default(Size::new(1400, 760), CV_8UC3, Scalar::all(255.0))?;
    let font = imgproc::FONT_HERSHEY_SIMPLEX;
    text(&mut img, title, Point::new(20, 28), 0.6, c(BLACK))?;
    if epochs.is_empty() {
        imgproc::put_text(
            &mut img,
            "no visual-odometry epochs",
            Point::new(40, 120),
            font,
            0.8,
            c(RED),
            2,
            LINE_AA,
            false,
        )?;
        return imgcodecs::imwrite(path.as_os_str(), &img, &Vector::new()).map(|_| ());
    }
    // track: east to the right, north up, equal scale
    let (en, ee) = (
        limits(
            epochs
                .iter()
                .flat_map(|e| [e.truth_ned_m[0], e.est_ned_m[0]]),
        ),
        limits(
            epochs
                .iter()
                .flat_map(|e| [e.truth_ned_m[1], e.est_ned_m[1]]),
        ),
    );
    let track = Axes::track(en, ee);
    let (hn, vn) = (axes.horizontal, axes.vertical);
    track.frame(
        &mut img,
        &format!("track ({vn} up, {hn} right, equal scale)"),
        &format!("{hn} [m]"),
        &format!("{vn} [m]"),
    )?;
    let every = (epochs.len() / 12).max(1);
    // ellipses far smaller than the track (a long straight flight) are drawn magnified, and the
    // legend says by how much
    let px_per_m = f64::from(track.w) / (track.xmax - track.xmin);
    let mut major: Vec<f64> = epochs
        .iter()
        .step_by(every)
        .map(|e| k * e.sigma_n_m.max(e.sigma_e_m) * px_per_m)
        .filter(|r| r.is_finite() && *r > 0.0)
        .collect();
    major.sort_by(f64::total_cmp);
    let median_px = major.get(major.len() / 2).copied().unwrap_or(0.0);
    let magnify = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0]
        .into_iter()
        .find(|m| median_px * m >= 10.0)
        .unwrap_or(100.0);
    let truth: Vec<(f64, f64)> = epochs
        .iter()
        .map(|e| (e.truth_ned_m[1], e.truth_ned_m[0]))
        .collect();
    let est: Vec<(f64, f64)> = epochs
        .iter()
        .map(|e| (e.est_ned_m[1], e.est_ned_m[0]))
        .collect();
    track.polyline(&mut img, &truth, BLACK, 2)?;
    track.polyline(&mut img, &est, BLUE, 2)?;
    for e in epochs.iter().step_by(every) {
        let cov = [e.sigma_n_m.powi(2), e.cov_ne_m2, e.sigma_e_m.powi(2)];
        let pts = ellipse(e.est_ned_m[0], e.est_ned_m[1], cov, k * magnify);
        track.polyline(&mut img, &pts, ORANGE, 2)?;
    }
    let ell = if magnify > 1.0 {
        format!("{k}-sigma ellipse, drawn x{magnify} (every {every}th epoch)")
    } else {
        format!("{k}-sigma ellipse (every {every}th epoch)")
    };
    legend(
        &mut img,
        &track,
        &[
            ("truth", BLACK, Key::Line(2)),
            ("estimate", BLUE, Key::Line(2)),
            (&ell, ORANGE, Key::Line(1)),
        ],
        false,
    )?;
    // errors against time with bands
    let t0 = epochs[0].t_us as f64 * 1e-6;
    let t: Vec<f64> = epochs.iter().map(|e| e.t_us as f64 * 1e-6 - t0).collect();
    for (row, (name, axis)) in [(vn, 0usize), (hn, 1usize)].iter().enumerate() {
        let err: Vec<f64> = epochs
            .iter()
            .map(|e| e.est_ned_m[*axis] - e.truth_ned_m[*axis])
            .collect();
        let sig: Vec<f64> = epochs
            .iter()
            .map(|e| if *axis == 0 { e.sigma_n_m } else { e.sigma_e_m })
            .collect();
        let hi: Vec<f64> = sig.iter().map(|s| k * s).collect();
        let lo: Vec<f64> = sig.iter().map(|s| -k * s).collect();
        let (ymin, ymax) = limits(
            err.iter()
                .copied()
                .chain(hi.iter().copied())
                .chain(lo.iter().copied()),
        );
        let ax = Axes::side(row, t.last().copied().unwrap_or(1.0).max(1.0), ymin, ymax);
        ax.band(&mut img, &t, &lo, &hi)?;
        ax.frame(
            &mut img,
            &format!("{name} error against time"),
            time_label,
            &format!("{name} error [m]"),
        )?;
        let pts: Vec<(f64, f64)> = t.iter().copied().zip(err.iter().copied()).collect();
        ax.polyline(&mut img, &pts, BLUE, 2)?;
        ax.polyline(&mut img, &[(0.0, 0.0), (ax.xmax, 0.0)], BLACK, 1)?;
        let band = format!("+/-{k} sigma stated");
        legend(
            &mut img,
            &ax,
            &[("error", BLUE, Key::Line(2)), (&band, LIGHT, Key::Fill)],
            true,
        )?;
    }
    imgcodecs::imwrite(path.as_os_str(), &img, &Vector::new()).map(|_| ())
}

const PALETTE: [(f64, f64, f64); 8] = [
    (200.0, 80.0, 20.0),
    (40.0, 40.0, 210.0),
    (40.0, 160.0, 40.0),
    (160.0, 40.0, 160.0),
    (0.0, 140.0, 200.0),
    (120.0, 120.0, 0.0),
    (90.0, 90.0, 90.0),
    (200.0, 0.0, 120.0),
];

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Box plots (median, quartiles, whiskers at 1.5 IQR, outliers as dots), one per group, like
/// thesis Figure 2.9.
///
/// # Errors
/// OpenCV drawing or writing errors.
pub fn box_plot_png(
    path: &std::path::Path,
    groups: &[(String, Vec<f64>)],
    title: &str,
    ylabel: &str,
) -> opencv::Result<()> {
    let w = (160 + 110 * groups.len() as i32).max(600);
    let mut img = Mat::new_size_with_default(Size::new(w, 560), CV_8UC3, Scalar::all(255.0))?;
    let (ymin, ymax) = limits(groups.iter().flat_map(|(_, v)| v.iter().copied()));
    let ax = Axes {
        x0: 100,
        y0: 60,
        w: w - 140,
        h: 400,
        xmin: 0.0,
        xmax: groups.len() as f64,
        ymin,
        ymax,
    };
    ax.frame_ticks(&mut img, title, "", ylabel, (false, true))?;
    for (i, (name, vals)) in groups.iter().enumerate() {
        let mut v: Vec<f64> = vals.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let x = i as f64 + 0.5;
        let col = PALETTE[i % PALETTE.len()];
        if !v.is_empty() {
            let (q1, med, q3) = (quantile(&v, 0.25), quantile(&v, 0.5), quantile(&v, 0.75));
            let iqr = q3 - q1;
            let lo = v
                .iter()
                .copied()
                .find(|a| *a >= q1 - 1.5 * iqr)
                .unwrap_or(q1);
            let hi = v
                .iter()
                .rev()
                .copied()
                .find(|a| *a <= q3 + 1.5 * iqr)
                .unwrap_or(q3);
            let (a, b) = (ax.map(x - 0.3, q3), ax.map(x + 0.3, q1));
            imgproc::rectangle(
                &mut img,
                opencv::core::Rect::new(a.x, a.y, b.x - a.x, (b.y - a.y).max(1)),
                c(col),
                2,
                imgproc::LINE_8,
                0,
            )?;
            ax.polyline(&mut img, &[(x - 0.3, med), (x + 0.3, med)], col, 3)?;
            ax.polyline(&mut img, &[(x, q3), (x, hi)], col, 1)?;
            ax.polyline(&mut img, &[(x, q1), (x, lo)], col, 1)?;
            ax.polyline(&mut img, &[(x - 0.15, hi), (x + 0.15, hi)], col, 1)?;
            ax.polyline(&mut img, &[(x - 0.15, lo), (x + 0.15, lo)], col, 1)?;
            for o in v.iter().filter(|a| **a < lo || **a > hi) {
                imgproc::circle(&mut img, ax.map(x, *o), 3, c(col), 1, LINE_AA, 0)?;
            }
        }
        let p = ax.map(x, ymin);
        let (nw, _) = text_size(name, 0.4);
        text(
            &mut img,
            name,
            Point::new(p.x - nw / 2, p.y + 36),
            0.4,
            c(BLACK),
        )?;
        let count = format!("n={}", v.len());
        let (cw, _) = text_size(&count, 0.35);
        text(
            &mut img,
            &count,
            Point::new(p.x - cw / 2, p.y + 52),
            0.35,
            c(BLACK),
        )?;
    }
    imgcodecs::imwrite(path.as_os_str(), &img, &Vector::new()).map(|_| ())
}

/// Curves y(x), one colour per named series (e.g. expanded uncertainty against distance, thesis
/// Figure 2.17).
///
/// # Errors
/// OpenCV drawing or writing errors.
pub fn curves_png(
    path: &std::path::Path,
    series: &[(String, Vec<(f64, f64)>)],
    title: &str,
    xlabel: &str,
    ylabel: &str,
) -> opencv::Result<()> {
    let mut img = Mat::new_size_with_default(Size::new(900, 560), CV_8UC3, Scalar::all(255.0))?;
    let (xmin, xmax) = limits(series.iter().flat_map(|(_, v)| v.iter().map(|p| p.0)));
    let (_, ymax) = limits(series.iter().flat_map(|(_, v)| v.iter().map(|p| p.1)));
    let ax = Axes::standard(xmin.max(0.0), xmax, 0.0, ymax);
    ax.frame(&mut img, title, xlabel, ylabel)?;
    let mut keys = Vec::new();
    for (i, (name, pts)) in series.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        ax.polyline(&mut img, pts, col, 2)?;
        keys.push((name.as_str(), col, Key::Line(2)));
    }
    legend(&mut img, &ax, &keys, false)?;
    imgcodecs::imwrite(path.as_os_str(), &img, &Vector::new()).map(|_| ())
}

/// The sensitivity figure. Left: stacked areas of the cumulative per-source variance against
/// time, each source alone per step and summed (the thesis's eq 2.16 view, which ranks the
/// per-step noise). Right: what halving each source does to the final expanded uncertainty under
/// the exact propagation the stated covariance uses (calibration errors add up linearly there,
/// so they weigh more than in the left panel) — the ranking the text reports.
///
/// # Errors
/// OpenCV drawing or writing errors.
pub fn sensitivity_png(
    path: &std::path::Path,
    t_s: &[f64],
    names: &[&str],
    layers: &[Vec<f64>],
    halved_change_pct: &[(String, f64)],
    title: &str,
) -> opencv::Result<()> {
    let mut img = Mat::new_size_with_default(Size::new(1400, 600), CV_8UC3, Scalar::all(255.0))?;
    text(&mut img, title, Point::new(20, 28), 0.6, c(BLACK))?;
    let n = t_s.len();
    let mut top = vec![0.0f64; n];
    let total_max = (0..n)
        .map(|i| {
            layers
                .iter()
                .map(|l| l.get(i).copied().unwrap_or(0.0))
                .sum::<f64>()
        })
        .fold(0.0, f64::max);
    let ax = Axes {
        x0: 100,
        y0: 80,
        w: 620,
        h: 420,
        xmin: 0.0,
        xmax: t_s.last().copied().unwrap_or(1.0).max(1e-3),
        ymin: 0.0,
        ymax: (total_max * 1.05).max(1e-9),
    };
    let mut keys = Vec::new();
    for (k, layer) in layers.iter().enumerate() {
        let lo = top.clone();
        for (i, v) in top.iter_mut().enumerate() {
            *v += layer.get(i).copied().unwrap_or(0.0);
        }
        let col = PALETTE[k % PALETTE.len()];
        let mut poly: Vector<Point> = t_s.iter().zip(&top).map(|(x, y)| ax.map(*x, *y)).collect();
        for (x, y) in t_s.iter().zip(&lo).rev() {
            poly.push(ax.map(*x, *y));
        }
        let mut all = Vector::<Vector<Point>>::new();
        all.push(poly);
        imgproc::fill_poly(&mut img, &all, c(col), LINE_AA, 0, Point::new(0, 0))?;
        keys.push((names.get(k).copied().unwrap_or("?"), col, Key::Fill));
    }
    ax.frame(
        &mut img,
        "per-step view: each source alone, summed (eq 2.16)",
        "time since VO start [s]",
        "var_n + var_e [m^2]",
    )?;
    legend(&mut img, &ax, &keys, false)?;
    // right: change of the final U with each source halved
    let lo = halved_change_pct
        .iter()
        .map(|(_, v)| *v)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::min)
        .min(-1.0);
    let bx = Axes {
        x0: 960,
        y0: 80,
        w: 400,
        h: 420,
        xmin: (lo * 1.1).floor(),
        xmax: 0.0,
        ymin: 0.0,
        ymax: halved_change_pct.len().max(1) as f64,
    };
    bx.frame_ticks(
        &mut img,
        "exact propagation: final U with the source halved",
        "change of the final U [%]",
        "",
        (true, false),
    )?;
    let bar_h = (f64::from(bx.h) / bx.ymax * 0.6) as i32;
    for (i, (name, v)) in halved_change_pct.iter().enumerate() {
        let y = bx.ymax - i as f64 - 0.5;
        let (a, b) = (bx.map(v.max(bx.xmin), y), bx.map(0.0, y));
        if v.is_finite() {
            imgproc::rectangle(
                &mut img,
                opencv::core::Rect::new(a.x, a.y - bar_h / 2, (b.x - a.x).max(1), bar_h),
                c(BLUE),
                -1,
                imgproc::LINE_8,
                0,
            )?;
        }
        let (tw, _) = text_size(name, 0.4);
        text(
            &mut img,
            name,
            Point::new(bx.x0 - 8 - tw, a.y + 5),
            0.4,
            c(BLACK),
        )?;
        // the value inside the plot, left of the bar's end (or of the axis for a short bar)
        let label = if v.abs() < 0.05 {
            "0.0 %".to_string()
        } else {
            format!("{v:+.1} %")
        };
        let (lw, _) = text_size(&label, 0.38);
        let outside = a.x.min(b.x) - lw - 6;
        let (at, col) = if outside >= bx.x0 + 2 {
            (outside, BLACK)
        } else {
            (a.x + 6, (255.0, 255.0, 255.0))
        };
        text(&mut img, &label, Point::new(at, a.y + 5), 0.38, c(col))?;
    }
    imgcodecs::imwrite(path.as_os_str(), &img, &Vector::new()).map(|_| ())
}

/// One consecutive pair of a real flight for [`pairs_png`]: where GPS put the earlier frame
/// (north, east, m), GPS's step, VO's step and its stated covariance [var_n, cov_ne, var_e] when
/// estimated, and whether GPS says the frames overlap.
pub struct PairStep {
    pub from_ne_m: [f64; 2],
    pub gps_ne_m: [f64; 2],
    pub vo: Option<([f64; 2], [f64; 3])>,
    pub overlaps: bool,
}

/// The real-flight figure: the GPS track with each estimated pair's VO step drawn from GPS at
/// its earlier frame (blue, with its k-σ ellipse; black dot = GPS at the later frame; red cross =
/// an overlapping pair with no estimate), and per pair the relative error and |VO| / |GPS|.
///
/// # Errors
/// OpenCV drawing or writing errors.
pub fn pairs_png(
    path: &std::path::Path,
    steps: &[PairStep],
    k: f64,
    title: &str,
) -> opencv::Result<()> {
    let mut img = Mat::new_size_with_default(Size::new(1400, 760), CV_8UC3, Scalar::all(255.0))?;
    text(&mut img, title, Point::new(20, 28), 0.55, c(BLACK))?;
    let to = |s: &PairStep| {
        [
            s.from_ne_m[0] + s.gps_ne_m[0],
            s.from_ne_m[1] + s.gps_ne_m[1],
        ]
    };
    let (en, ee) = (
        limits(steps.iter().flat_map(|s| [s.from_ne_m[0], to(s)[0]])),
        limits(steps.iter().flat_map(|s| [s.from_ne_m[1], to(s)[1]])),
    );
    let track = Axes::track(en, ee);
    track.frame(
        &mut img,
        "GPS track and each pair's VO step from GPS at its first frame",
        "east [m]",
        "north [m]",
    )?;
    let ell = format!("{k}-sigma ellipse of the step");
    legend(
        &mut img,
        &track,
        &[
            ("GPS track", GREY, Key::Line(1)),
            ("VO step", BLUE, Key::Line(2)),
            ("GPS at the pair's end", BLACK, Key::Dot),
            (&ell, ORANGE, Key::Line(1)),
            ("overlap, no estimate", RED, Key::Cross),
        ],
        false,
    )?;
    let gps: Vec<(f64, f64)> = steps
        .iter()
        .map(|s| (s.from_ne_m[1], s.from_ne_m[0]))
        .chain(steps.last().map(|s| (to(s)[1], to(s)[0])))
        .collect();
    track.polyline(&mut img, &gps, GREY, 1)?;
    for s in steps {
        let [n0, e0] = s.from_ne_m;
        match s.vo {
            Some((d, cov)) => {
                let end = (n0 + d[0], e0 + d[1]);
                track.polyline(&mut img, &ellipse(end.0, end.1, cov, k), ORANGE, 1)?;
                track.polyline(&mut img, &[(e0, n0), (end.1, end.0)], BLUE, 2)?;
                let g = to(s);
                imgproc::circle(&mut img, track.map(g[1], g[0]), 3, c(BLACK), -1, LINE_AA, 0)?;
            }
            None if s.overlaps => {
                let p = track.map(e0, n0);
                for (dx, dy) in [(4, 4), (4, -4)] {
                    imgproc::line(
                        &mut img,
                        Point::new(p.x - dx, p.y - dy),
                        Point::new(p.x + dx, p.y + dy),
                        c(RED),
                        2,
                        LINE_AA,
                        0,
                    )?;
                }
            }
            None => {}
        }
    }
    // per pair: relative error and length ratio; failures of overlapping pairs in red at 0
    let n = steps.len().max(1) as f64;
    let rel: Vec<(f64, Option<f64>, Option<f64>)> = steps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let g = s.gps_ne_m[0].hypot(s.gps_ne_m[1]);
            let v = s.vo.filter(|_| g > 0.0).map(|(d, _)| {
                let err = (d[0] - s.gps_ne_m[0]).hypot(d[1] - s.gps_ne_m[1]);
                (100.0 * err / g, d[0].hypot(d[1]) / g)
            });
            (i as f64, v.map(|x| x.0), v.map(|x| x.1))
        })
        .collect();
    for (row, (name, ymax, pick)) in [
        (
            "relative error [%] per pair (red: overlapping, no estimate)",
            100.0,
            0usize,
        ),
        ("|VO| / |GPS| per pair", 2.0, 1usize),
    ]
    .into_iter()
    .enumerate()
    {
        let ax = Axes::side(row, n, 0.0, ymax);
        ax.frame(
            &mut img,
            name,
            "pair",
            if pick == 0 {
                "relative error [%]"
            } else {
                "|VO| / |GPS|"
            },
        )?;
        if pick == 1 {
            ax.polyline(&mut img, &[(0.0, 1.0), (n, 1.0)], BLACK, 1)?;
        }
        for (s, (i, e, r)) in steps.iter().zip(&rel) {
            let v = if pick == 0 { *e } else { *r };
            match v {
                Some(y) => {
                    let p = ax.map(*i, y.min(ymax));
                    imgproc::circle(&mut img, p, 3, c(BLUE), -1, LINE_AA, 0)?;
                }
                None if s.overlaps => {
                    let p = ax.map(*i, 0.0);
                    imgproc::line(
                        &mut img,
                        Point::new(p.x, p.y),
                        Point::new(p.x, p.y - 8),
                        c(RED),
                        2,
                        LINE_AA,
                        0,
                    )?;
                }
                None => {}
            }
        }
    }
    imgcodecs::imwrite(path.as_os_str(), &img, &Vector::new()).map(|_| ())
}
