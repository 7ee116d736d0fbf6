//! The filter's linear algebra: a five-state Kalman filter on the air
//! column, its rate, the scale's offset, the model's wandering error and
//! the physics track's offset.

pub(super) const N: usize = 5;
/// Indices of the state: the air column (mm), its rate (mm/s), the offset
/// of the scale's air column (mm), the model's slowly wandering error (mm),
/// the offset of the resonance's air column (mm: the error of the assumed
/// end correction beta r, a constant of the container).
pub(super) const H: usize = 0;
pub(super) const V: usize = 1;
pub(super) const B: usize = 2;
pub(super) const E: usize = 3;
pub(super) const D: usize = 4;

pub(super) type Vector = nalgebra::SVector<f64, N>;
pub(super) type Matrix = nalgebra::SMatrix<f64, N, N>;

/// How the state moves between two frames.
#[derive(Debug, Clone, Copy)]
pub(super) struct Process {
    /// Spectral density of the rate's random walk, mm^2/s^3.
    pub rate_walk: f64,
    /// ...of the scale's offset, mm^2/s (a flared container moves it as
    /// the level rises).
    pub scale_offset_walk: f64,
    /// Time constant (s) and standard deviation (mm) of the model's error,
    /// a first-order process.
    pub model_tau: f64,
    pub model_sigma: f64,
    /// ...of the physics offset's walk, mm^2/s (the end correction of a
    /// shape that is not a cylinder changes as the column shortens).
    pub physics_offset_walk: f64,
}

/// The state and its covariance.
#[derive(Debug, Clone, Copy)]
pub(super) struct Kalman {
    pub x: Vector,
    pub p: Matrix,
}

impl Kalman {
    /// Over `dt`: a constant rate, and the walks of [`Process`].
    pub fn predict(&mut self, dt: f64, m: Process) {
        let (q, tau, sigma_e) = (m.rate_walk, m.model_tau, m.model_sigma);
        let phi = (-dt / tau).exp();
        let mut f = Matrix::identity();
        f[(H, V)] = dt;
        f[(E, E)] = phi;
        self.x = f * self.x;
        self.p = f * self.p * f.transpose();
        self.p[(H, H)] += q * dt.powi(3) / 3.0;
        self.p[(H, V)] += q * dt * dt / 2.0;
        self.p[(V, H)] += q * dt * dt / 2.0;
        self.p[(V, V)] += q * dt;
        self.p[(B, B)] += m.scale_offset_walk * dt;
        self.p[(D, D)] += m.physics_offset_walk * dt;
        self.p[(E, E)] += sigma_e * sigma_e * (1.0 - phi * phi);
    }

    /// The innovation of a measurement `z` = h . x with variance `r`, and
    /// its variance.
    pub fn innovation(&self, h: [f64; N], z: f64, r: f64) -> (f64, f64) {
        let h = Vector::from(h);
        (z - h.dot(&self.x), h.dot(&(self.p * h)) + r)
    }

    /// State `i` is unknown again: zero, with standard deviation `std`,
    /// uncorrelated with the rest.
    pub fn forget(&mut self, i: usize, std: f64) {
        self.x[i] = 0.0;
        for j in 0..N {
            self.p[(i, j)] = 0.0;
            self.p[(j, i)] = 0.0;
        }
        self.p[(i, i)] = std * std;
    }

    /// What is known of the level came from a witness whose error `e` is
    /// now a state: the level is that estimate less the error (of standard
    /// deviation `std`), so the level is as uncertain as both together
    /// while their sum stays as sharp as it was.
    pub fn blame(&mut self, e: usize, std: f64) {
        self.forget(e, std);
        self.p[(H, H)] += std * std;
        self.p[(H, e)] = -std * std;
        self.p[(e, H)] = -std * std;
    }

    /// One measurement `z` = h . x with variance `r`; the rate then held at
    /// or below zero (the air column cannot grow while liquid flows in).
    pub fn correct(&mut self, h: [f64; N], z: f64, r: f64) {
        let h = Vector::from(h);
        let ph = self.p * h;
        let gain = ph / (h.dot(&ph) + r);
        self.x += gain * (z - h.dot(&self.x));
        self.p -= gain * ph.transpose();
        self.x[V] = self.x[V].min(0.0);
    }
}
