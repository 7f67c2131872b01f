//! The twist-angle encoder: white noise, then quantization to whole counts.

use std::f64::consts::PI;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::EncoderConfig;

/// A seeded encoder model: the same seed gives the same readings.
#[derive(Debug, Clone)]
pub struct Encoder {
    count_rad: Option<f64>,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
}

impl Encoder {
    /// The encoder of `[plant.encoder]`, seeded. A deviation that is zero
    /// (or invalid, which validation refuses earlier) means no noise.
    pub fn new(config: &EncoderConfig, seed: u64) -> Self {
        let std_rad = config.noise_std_deg.to_radians();
        Encoder {
            count_rad: config
                .resolution_bits
                .map(|bits| 2.0 * PI / f64::from(1u32 << bits)),
            noise: Normal::new(0.0, std_rad).ok().filter(|_| std_rad > 0.0),
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The size of one count, rad (None: exact).
    pub fn count_rad(&self) -> Option<f64> {
        self.count_rad
    }

    /// One reading of the true angle.
    pub fn read(&mut self, true_angle_rad: f64) -> f64 {
        let noisy = match &self.noise {
            Some(n) => true_angle_rad + n.sample(&mut self.rng),
            None => true_angle_rad,
        };
        match self.count_rad {
            Some(q) => (noisy / q).round() * q,
            None => noisy,
        }
    }
}
