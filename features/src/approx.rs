//! Fast approximations of library functions, for the hot loops of
//! featurising and tracking (a frame takes hundreds of logarithms, and the
//! library's showed high in the service's profile).

/// Natural logarithm of a positive normal f32 to about 1e-5: the exponent
/// from the bits, the mantissa m in [1, 2) by ln m = 2 atanh((m-1)/(m+1))
/// to the 7th power. A frame takes a few hundred logarithms (peak
/// interpolation, tooth heights, the STFT's decibels).
pub fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let ln_m = 2.0 * t * (1.0 + t2 * (1.0 / 3.0 + t2 * (1.0 / 5.0 + t2 * (1.0 / 7.0))));
    exponent as f32 * std::f32::consts::LN_2 + ln_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_agrees_with_the_library() {
        for i in 0..2000 {
            let x = 10f32.powf(-30.0 + 0.03 * i as f32);
            let (fast, exact) = (ln(x), x.ln());
            assert!(
                (fast - exact).abs() < 2e-5 * exact.abs().max(1.0),
                "{x}: {fast} vs {exact}"
            );
        }
    }
}
