//! The force/torque sensor in the bottle holder and the scale under the
//! target container.
//!
//! F/T: the sensor is rigid with the bottle. Its x and y axes lie in the
//! tilt plane, pointing diagonally upwards when upright; z lies (nearly)
//! along the tilt axis, so Fx and Fy rise as the bottle empties and Fz barely
//! changes. It reads the weight of holder, bottle and liquid rotated into its
//! frame, the torque of that weight about its origin (the liquid's centre of
//! mass moves as it tilts and empties), the outflow's reaction, liquid slosh
//! after accelerations, a constant bias and white noise.
//!
//! Scale: container plus liquid weight, plus the jet's impact force while
//! pouring, through a load-cell filter, a display delay, an offset and gain
//! error, rounded to 1 g, once a second.

use std::collections::VecDeque;

use crate::params::{FtParams, ScaleParams};
use crate::rng::Rng;
use crate::source::{G, SourceBottle};

type V3 = [f64; 3];

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// What the sensor carries at one instant.
#[derive(Debug, Clone, Copy)]
pub struct FtLoad {
    /// Tilt, rad, and angular acceleration, rad/s^2.
    pub tilt: f64,
    pub angular_accel: f64,
    /// Liquid volume in the bottle, ml, and its density, g/ml.
    pub liquid_ml: f64,
    pub density: f64,
    /// Outflow, ml/s, and its exit speed, m/s.
    pub outflow_ml_s: f64,
    pub exit_speed_m_s: f64,
}

#[derive(Debug, Clone)]
pub struct FtSensor {
    p: FtParams,
    bottle: SourceBottle,
    axes: [V3; 3],
    slosh_x: f64,
    slosh_v: f64,
    rng: Rng,
}

impl FtSensor {
    pub fn new(p: FtParams, bottle: SourceBottle, rng: Rng) -> Self {
        let phi = p.axis_elevation_deg.to_radians();
        let psi = p.axis_yaw_deg.to_radians();
        let x: V3 = [phi.cos(), 0.0, phi.sin()];
        let y: V3 = [-phi.sin(), 0.0, phi.cos()];
        let z: V3 = [0.0, -1.0, 0.0];
        let mix = |a: V3, b: V3, ca: f64, cb: f64| {
            [
                a[0] * ca + b[0] * cb,
                a[1] * ca + b[1] * cb,
                a[2] * ca + b[2] * cb,
            ]
        };
        let axes = [
            mix(x, z, psi.cos(), psi.sin()),
            y,
            mix(x, z, -psi.sin(), psi.cos()),
        ];
        Self {
            p,
            bottle,
            axes,
            slosh_x: 0.0,
            slosh_v: 0.0,
            rng,
        }
    }

    /// One sample (Fx, Fy, Fz in N; Tx, Ty, Tz in N·m); advances slosh by `dt`.
    pub fn sample(&mut self, load: &FtLoad, dt: f64) -> [f64; 6] {
        let liquid_kg = load.liquid_ml * load.density / 1000.0;
        let bottle_kg = self.bottle.mass_g / 1000.0;
        // Slosh: a damped mode driven by the tilt acceleration.
        let w = std::f64::consts::TAU * self.p.slosh_hz;
        let acc = -2.0 * self.p.slosh_damping * w * self.slosh_v
            - w * w * self.slosh_x
            - 0.05 * load.angular_accel;
        self.slosh_v += acc * dt;
        self.slosh_x += self.slosh_v * dt;
        // Gravity in the bottle frame (world z up, tilt about world y).
        let (s, c) = load.tilt.sin_cos();
        let g_b: V3 = [G * s, 0.0, -G * c];
        // Positions relative to the sensor origin (bottle frame, m).
        let lever = self.p.lever_m;
        let mount_z = 0.5 * self.bottle.height_mm / 1000.0;
        let r_body = self.bottle.body_radius_mm / 1000.0;
        let fill_m = load.liquid_ml / (std::f64::consts::PI * r_body * r_body * 1e6);
        let liquid_pos: V3 = [
            lever + 0.25 * r_body * s.clamp(0.0, 1.0),
            0.0,
            0.5 * fill_m - mount_z,
        ];
        let bottle_pos: V3 = [lever, 0.0, 0.45 * self.bottle.height_mm / 1000.0 - mount_z];
        let tool_pos: V3 = [0.3 * lever, 0.0, 0.0];
        let masses = [
            (self.p.tool_mass_kg, tool_pos),
            (bottle_kg, bottle_pos),
            (liquid_kg, liquid_pos),
        ];
        let mut force = [0.0; 3];
        let mut torque = [0.0; 3];
        for (m, r) in masses {
            let f = [m * g_b[0], m * g_b[1], m * g_b[2]];
            let t = cross(r, f);
            for k in 0..3 {
                force[k] += f[k];
                torque[k] += t[k];
            }
        }
        // Slosh moves liquid along the bottle's x; outflow pushes back on the bottle.
        force[0] += liquid_kg * w * w * self.slosh_x;
        let reaction = load.outflow_ml_s * load.density / 1000.0 / 1000.0 * load.exit_speed_m_s;
        force[0] -= reaction * c;
        force[2] -= reaction * s;
        let mut out = [0.0; 6];
        for (k, axis) in self.axes.iter().enumerate() {
            out[k] = dot(force, *axis) + self.p.bias[k] + self.p.force_noise_n * self.rng.normal();
            out[k + 3] = dot(torque, *axis)
                + self.p.bias[k + 3]
                + self.p.torque_noise_nm * self.rng.normal();
        }
        out
    }
}

/// One displayed scale reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaleSample {
    /// Time the reading was displayed, s since the cell started.
    pub time_s: f64,
    /// Displayed gross mass, g (1 g resolution).
    pub mass_g: f64,
    /// The display marked the reading stable.
    pub stable: bool,
}

#[derive(Debug, Clone)]
pub struct Scale {
    p: ScaleParams,
    filtered_g: f64,
    /// Filtered load history at the physics rate, newest last.
    history: VecDeque<f64>,
    delay_ticks: usize,
    next_reading_s: f64,
    last_reading: Option<f64>,
    rng: Rng,
}

impl Scale {
    pub fn new(p: ScaleParams, initial_load_g: f64, tick_s: f64, rng: Rng) -> Self {
        let delay_ticks = (p.delay_s / tick_s).round() as usize;
        Self {
            next_reading_s: p.phase_s,
            filtered_g: initial_load_g,
            history: VecDeque::from(vec![initial_load_g; delay_ticks + 1]),
            delay_ticks,
            last_reading: None,
            p,
            rng,
        }
    }

    /// Feeds the true load (g-force) for one tick ending at `now_s`; returns a
    /// reading when the display updates.
    pub fn tick(&mut self, load_g: f64, now_s: f64, tick_s: f64) -> Option<ScaleSample> {
        let k = 1.0 - (-tick_s / self.p.settle_s).exp();
        self.filtered_g += k * (load_g - self.filtered_g);
        self.history.push_back(self.filtered_g);
        while self.history.len() > self.delay_ticks + 1 {
            self.history.pop_front();
        }
        if now_s + 1e-9 < self.next_reading_s {
            return None;
        }
        self.next_reading_s += 1.0;
        let delayed = self.history.front().copied().unwrap_or(self.filtered_g);
        let raw = delayed * (1.0 + self.p.gain_error)
            + self.p.offset_g
            + self.p.noise_g * self.rng.normal();
        let mass_g = raw.round();
        let stable = self
            .last_reading
            .is_some_and(|prev| (prev - mass_g).abs() <= 1.0);
        self.last_reading = Some(mass_g);
        Some(ScaleSample {
            time_s: now_s,
            mass_g,
            stable,
        })
    }
}
