//! Bell's slip law for the unbinding of a crosslinker (paper Eqs. 3–4, docs/MODEL.md §5):
//! k_off(F) = k_off,0 · exp(F·Δx / k_BT), the per-step probability p_off = 1 − exp(−k_off Δt).

/// Thermal energy k_BT at 37 °C (pN·µm), the paper's value.
pub const THERMAL_ENERGY: f64 = 4.28e-3;

/// Bell's bond length Δx (µm): 0.5 nm.
pub const BOND_LENGTH: f64 = 5e-4;

/// The exponent F·Δx/k_BT is capped here: beyond it k_off·Δt is infinite for any Δt a run
/// uses (p_off = 1), and the cap keeps the rate finite.
const MAX_EXPONENT: f64 = 700.0;

/// Bell's law with its three constants.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bell {
    /// Force-free unbinding rate k_off,0 (1/s); 0 makes the bond covalent (it never breaks).
    pub rate: f64,
    /// Bond length Δx (µm).
    pub bond_length: f64,
    /// Thermal energy k_BT (pN·µm).
    pub thermal_energy: f64,
}

impl Bell {
    /// The unbinding rate k_off(F) (1/s, Eq. 4) at axial tension `tension` (pN). Compression
    /// counts as no force (docs/MODEL.md §5): the bond is not pushed apart.
    pub fn rate(&self, tension: f64) -> f64 {
        if self.rate == 0.0 {
            return 0.0;
        }
        let f = if tension > 0.0 { tension } else { 0.0 };
        let x = (f * self.bond_length / self.thermal_energy).min(MAX_EXPONENT);
        self.rate * x.exp()
    }

    /// The probability 1 − exp(−k_off(F)·Δt) that a bond under `tension` (pN) breaks within
    /// `dt` (s) (Eq. 3).
    pub fn probability(&self, tension: f64, dt: f64) -> f64 {
        -(-self.rate(tension) * dt.max(0.0)).exp_m1()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bell_rate_and_probability() {
        let b = Bell {
            rate: 1e-4,
            bond_length: BOND_LENGTH,
            thermal_energy: THERMAL_ENERGY,
        };
        assert_eq!(b.rate(0.0), 1e-4);
        assert_eq!(b.rate(-50.0), 1e-4);
        let f = 10.0;
        let expect = 1e-4 * (f * 5e-4 / 4.28e-3f64).exp();
        assert!((b.rate(f) - expect).abs() <= 1e-15 * expect);
        assert_eq!(b.probability(1e9, 1.0), 1.0);
        let p = b.probability(0.0, 2.0);
        assert!((p - (1.0 - (-2e-4f64).exp())).abs() < 1e-16);
        let covalent = Bell { rate: 0.0, ..b };
        assert_eq!(covalent.rate(1e12), 0.0);
        assert_eq!(covalent.probability(f64::INFINITY, 1e9), 0.0);
    }
}
