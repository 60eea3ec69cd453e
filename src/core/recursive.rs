//! The closed form of the nadir recursion, eq 2.4–2.6 (thesis Figure 2.7).

/// One point of the closed-form curve.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RecursivePoint {
    pub step: u32,
    /// Standard uncertainty u_x(i), m.
    pub u_m: f64,
    /// Expanded uncertainty U = k·u_x(i), m.
    #[serde(rename = "U_m")]
    pub big_u_m: f64,
}

/// Ground metres per pixel of disparity at altitude `h_m`: μ/f·h.
pub fn metres_per_px(focal_mm: f64, pixel_um: f64, h_m: f64) -> f64 {
    (pixel_um * 1e-6) / (focal_mm * 1e-3) * h_m
}

/// Eq 2.6: u_x(i) = √(i·u²_Δp·(μ/f)²·h² + u²_x(0)).
pub fn closed_form(i: u32, u_dp_px: f64, m_per_px: f64, u0_m: f64) -> f64 {
    (f64::from(i) * (u_dp_px * m_per_px).powi(2) + u0_m * u0_m).sqrt()
}

/// Eq 2.4 applied `steps` times: u_x(i) = √(u²_Δp·(μ/f)²·h² + u²_x(i−1)).
pub fn recursion(
    steps: u32,
    u_dp_px: f64,
    m_per_px: f64,
    u0_m: f64,
    k: f64,
) -> Vec<RecursivePoint> {
    let mut u = u0_m;
    let mut out = Vec::with_capacity(steps as usize + 1);
    out.push(RecursivePoint {
        step: 0,
        u_m: u,
        big_u_m: k * u,
    });
    for step in 1..=steps {
        u = ((u_dp_px * m_per_px).powi(2) + u * u).sqrt();
        out.push(RecursivePoint {
            step,
            u_m: u,
            big_u_m: k * u,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figure_2_7_exceeds_5_m_after_20_estimates_at_10_px() {
        let m = metres_per_px(24.0, 21.8, 50.0);
        let u = closed_form(20, 10.0, m, 0.1);
        // 10 px · 0.04542 m/px = 0.4542 m per step; √20 · 0.4542 = 2.031; with u0: 2.034 m
        assert!((u - 2.0336).abs() < 1e-3, "u = {u}");
        assert!(3.0 * u > 5.0);
        // and at 2 px it stays near 1.2 m
        assert!((3.0 * closed_form(20, 2.0, m, 0.1) - 1.255).abs() < 1e-3);
    }

    #[test]
    fn recursion_agrees_with_closed_form() {
        let m = metres_per_px(24.0, 21.8, 50.0);
        for u_dp in [2.0, 6.0, 10.0, 18.0] {
            let r = recursion(20, u_dp, m, 0.1, 3.0);
            for p in &r {
                let c = closed_form(p.step, u_dp, m, 0.1);
                assert!((p.u_m - c).abs() < 1e-12 * c.max(1.0));
                assert!((p.big_u_m - 3.0 * c).abs() < 1e-11);
            }
        }
    }
}
