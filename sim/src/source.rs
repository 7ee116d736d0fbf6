//! The source bottle: geometry, how much it holds at each tilt before liquid
//! reaches the lip, and the weir flow over the lip.
//!
//! The bottle is axisymmetric (body, shoulder cone, neck). Tilted by theta
//! towards +x, a point (x, z) of the bottle frame sits at world height
//! `z cos(theta) - x sin(theta)`; the liquid fills the bottle below the
//! horizontal plane through its surface. [`LipTable`] integrates, once per
//! bottle, the volume below the plane through the lip and the free-surface
//! area there, for every tilt.

use std::f64::consts::PI;

/// Gravitational acceleration, m/s^2.
pub const G: f64 = 9.81;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    /// 64 g plastic bottle (the training source of MP-Net).
    S1,
    /// 44 g thin plastic cup.
    S2,
    /// 484 g glass jug.
    S3,
}

impl SourceKind {
    pub const ALL: [SourceKind; 3] = [SourceKind::S1, SourceKind::S2, SourceKind::S3];

    pub fn parse(s: &str) -> Option<SourceKind> {
        match s.to_ascii_uppercase().as_str() {
            "S1" => Some(SourceKind::S1),
            "S2" => Some(SourceKind::S2),
            "S3" => Some(SourceKind::S3),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SourceKind::S1 => "S1",
            SourceKind::S2 => "S2",
            SourceKind::S3 => "S3",
        }
    }
}

/// Geometry and mass of a source container, mm and g.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceBottle {
    pub kind: SourceKind,
    pub mass_g: f64,
    pub body_radius_mm: f64,
    /// Height where the body ends and the shoulder begins.
    pub shoulder_mm: f64,
    /// Height where the neck begins.
    pub neck_mm: f64,
    pub height_mm: f64,
    pub mouth_radius_mm: f64,
    /// A pouring spout narrows the stream to this width, mm.
    pub spout_width_mm: Option<f64>,
}

impl SourceBottle {
    pub fn new(kind: SourceKind, spout: bool) -> Self {
        let (mass_g, body, shoulder, neck, height, mouth) = match kind {
            SourceKind::S1 => (64.0, 45.0, 150.0, 185.0, 200.0, 16.0),
            SourceKind::S2 => (44.0, 46.0, 160.0, 160.0, 160.0, 46.0),
            SourceKind::S3 => (484.0, 48.0, 140.0, 165.0, 180.0, 24.0),
        };
        Self {
            kind,
            mass_g,
            body_radius_mm: body,
            shoulder_mm: shoulder,
            neck_mm: neck,
            height_mm: height,
            mouth_radius_mm: mouth,
            spout_width_mm: spout.then_some(9.0),
        }
    }

    /// Inner radius at height z along the axis, mm.
    pub fn radius_at(&self, z: f64) -> f64 {
        if z <= self.shoulder_mm {
            self.body_radius_mm
        } else if z <= self.neck_mm {
            let t = (z - self.shoulder_mm) / (self.neck_mm - self.shoulder_mm);
            self.body_radius_mm + (self.mouth_radius_mm - self.body_radius_mm) * t
        } else {
            self.mouth_radius_mm
        }
    }

    /// Capacity when upright, ml.
    pub fn capacity_ml(&self) -> f64 {
        volume_below(self, 0.0, self.height_mm + 1.0)
    }

    /// Narrow mouths let air in only in gulps: the flow glugs.
    pub fn glugs(&self) -> bool {
        self.mouth_radius_mm < 20.0 || self.spout_width_mm.is_some()
    }
}

const SLICES: usize = 240;

/// Volume (ml) of the bottle below world height `level` (mm) at tilt `theta` (rad).
fn volume_below(b: &SourceBottle, theta: f64, level: f64) -> f64 {
    let (s, c) = theta.sin_cos();
    let dz = b.height_mm / SLICES as f64;
    let mut v = 0.0;
    for i in 0..SLICES {
        let z = (i as f64 + 0.5) * dz;
        let r = b.radius_at(z);
        let area = if s.abs() < 1e-9 {
            if z * c < level { PI * r * r } else { 0.0 }
        } else {
            // Points with x > x0 are below the level.
            let x0 = (z * c - level) / s;
            segment_area(r, x0)
        };
        v += area * dz;
    }
    v / 1000.0
}

/// Area of the part of a disk of radius r with x > x0.
fn segment_area(r: f64, x0: f64) -> f64 {
    if x0 >= r {
        0.0
    } else if x0 <= -r {
        PI * r * r
    } else {
        r * r * (x0 / r).acos() - x0 * (r * r - x0 * x0).sqrt()
    }
}

/// Lip volume and surface area against tilt, tabulated every 0.25 degrees.
#[derive(Debug, Clone)]
pub struct LipTable {
    step_rad: f64,
    /// Volume held below the lip plane, ml (non-increasing in tilt).
    volume_ml: Vec<f64>,
    /// Free-surface area at the lip plane, mm^2.
    surface_mm2: Vec<f64>,
}

/// Largest tilt tabulated, degrees.
pub const MAX_TILT_DEG: f64 = 170.0;

impl LipTable {
    pub fn new(b: &SourceBottle) -> Self {
        let step_deg = 0.25;
        let n = (MAX_TILT_DEG / step_deg) as usize + 1;
        let step_rad = step_deg.to_radians();
        let mut volume_ml = Vec::with_capacity(n);
        let mut surface_mm2 = Vec::with_capacity(n);
        let mut running_min = f64::INFINITY;
        for i in 0..n {
            let theta = i as f64 * step_rad;
            let lip = b.height_mm * theta.cos() - b.mouth_radius_mm * theta.sin();
            let v = volume_below(b, theta, lip);
            running_min = running_min.min(v);
            volume_ml.push(running_min);
            let dh = 0.5;
            let dv = volume_below(b, theta, lip + dh) - v;
            // ml per mm -> mm^2; never let the surface vanish (head would diverge).
            surface_mm2.push((dv * 1000.0 / dh).max(200.0));
        }
        Self {
            step_rad,
            volume_ml,
            surface_mm2,
        }
    }

    fn lookup(&self, table: &[f64], theta: f64) -> f64 {
        let x = (theta.max(0.0) / self.step_rad).min((table.len() - 1) as f64);
        let k = (x.floor() as usize).min(table.len() - 2);
        let f = x - k as f64;
        table[k] * (1.0 - f) + table[k + 1] * f
    }

    /// Volume the bottle holds at tilt `theta` (rad) before it overflows, ml.
    pub fn volume_at(&self, theta: f64) -> f64 {
        self.lookup(&self.volume_ml, theta)
    }

    /// Free-surface area at the lip level, mm^2.
    pub fn surface_at(&self, theta: f64) -> f64 {
        self.lookup(&self.surface_mm2, theta)
    }

    /// -dV_lip/dtheta, ml/rad (how fast tilting pushes liquid over the lip).
    pub fn release_rate(&self, theta: f64) -> f64 {
        let d = self.step_rad * 4.0;
        ((self.volume_at(theta - d) - self.volume_at(theta + d)) / (2.0 * d)).max(0.0)
    }

    /// Smallest tilt at which `volume_ml` reaches the lip, rad.
    pub fn onset_tilt(&self, volume_ml: f64) -> f64 {
        let k = self.volume_ml.partition_point(|&v| v > volume_ml);
        k as f64 * self.step_rad
    }
}

/// Outflow over the lip, ml/s, for a liquid head `head_mm` above it.
///
/// Sharp-crested weir, q = Cd (2/3) sqrt(2 g) W h^(3/2), with W the wetted
/// chord of the circular mouth at depth h (or the spout width, if narrower).
pub fn weir_flow_ml_s(bottle: &SourceBottle, head_mm: f64, discharge_coeff: f64) -> f64 {
    if head_mm <= 0.0 {
        return 0.0;
    }
    let r = bottle.mouth_radius_mm;
    let h = head_mm.min(2.0 * r);
    let chord = 2.0 * (h * (2.0 * r - h)).sqrt();
    // The wetted area of a circular notch is about 2/3 of chord x depth.
    let mut width = 0.67 * chord;
    if let Some(spout) = bottle.spout_width_mm {
        width = width.min(spout);
    }
    let h_m = h / 1000.0;
    let w_m = width / 1000.0;
    let q_m3_s = discharge_coeff * (2.0 / 3.0) * (2.0 * G).sqrt() * w_m * h_m.powf(1.5);
    q_m3_s * 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lip_volume_starts_at_capacity_and_falls_with_tilt() {
        for kind in SourceKind::ALL {
            let b = SourceBottle::new(kind, false);
            let t = LipTable::new(&b);
            let cap = b.capacity_ml();
            assert!((t.volume_at(0.0) - cap).abs() / cap < 0.01, "{kind:?}");
            assert!(cap > 900.0, "{kind:?} holds only {cap} ml");
            let mut last = f64::INFINITY;
            for deg in (0..170).step_by(5) {
                let v = t.volume_at(f64::from(deg).to_radians());
                assert!(v <= last + 1e-9);
                last = v;
            }
            assert!(t.volume_at(160f64.to_radians()) < 0.05 * cap);
        }
    }

    #[test]
    fn open_cylinder_matches_the_closed_form() {
        // S2 is an open cylinder: V_lip = pi R^2 (H - R tan theta) for small tilts.
        let b = SourceBottle::new(SourceKind::S2, false);
        let t = LipTable::new(&b);
        let th = 20f64.to_radians();
        let expect = PI * 46.0 * 46.0 * (160.0 - 46.0 * th.tan()) / 1000.0;
        assert!((t.volume_at(th) - expect).abs() / expect < 0.01);
        assert!(t.onset_tilt(expect) <= th + 0.01 && t.onset_tilt(expect) >= th - 0.01);
    }

    #[test]
    fn weir_flow_grows_with_head_and_is_throttled_by_a_spout() {
        let open = SourceBottle::new(SourceKind::S1, false);
        let spout = SourceBottle::new(SourceKind::S1, true);
        let q3 = weir_flow_ml_s(&open, 3.0, 0.6);
        let q6 = weir_flow_ml_s(&open, 6.0, 0.6);
        assert!(q6 > 2.0 * q3 && q3 > 1.0, "{q3} {q6}");
        assert!(weir_flow_ml_s(&spout, 10.0, 0.6) < weir_flow_ml_s(&open, 10.0, 0.6));
        assert_eq!(weir_flow_ml_s(&open, -1.0, 0.6), 0.0);
    }
}
