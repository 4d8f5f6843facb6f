//! Sizing the seed search to the accuracy the sensors report for a prior.
//!
//! The profiles search the paper's region (phone ±5 m, ±60°), which suits a GPS fix good to a
//! few metres. Phones and drones report how good each fix is (Android `Location.getAccuracy()`
//! and `getBearingAccuracyDegrees()`, iOS `horizontalAccuracy` and `headingAccuracy`); in a
//! street canyon that is often 10 m or worse, and the truth is then outside the seeds. Given
//! those figures, the region grows to cover them and the seed count grows with it, so that the
//! seeds stay about as dense as the profile's.

use super::config::{LocalizerConfig, MAX_SEEDS};
use crate::error::{Error, Result};

/// The accuracy of a prior, as location APIs report it. A region smaller than the
/// configuration's is never searched: the accuracy only widens the search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorAccuracy {
    /// Horizontal position accuracy, metres: the radius of 68 % confidence (Android
    /// `Location.getAccuracy()`, iOS `horizontalAccuracy`). 0 keeps the configured radius.
    pub horizontal_m: f64,
    /// Heading (compass) accuracy, degrees: one standard deviation (Android
    /// `getBearingAccuracyDegrees()`, iOS `headingAccuracy`). 0 keeps the configured range.
    pub heading_deg: f64,
}

/// The seed radius is this many times the 68 % horizontal accuracy (for a Gaussian fix, a disc
/// holding ~83 %; the refinement converges from metres beyond the nearest seed).
pub const RADIUS_PER_HORIZONTAL: f64 = 1.25;
/// The seeds' yaw half-range is this many standard deviations of the heading (~92 %).
pub const YAW_PER_HEADING: f64 = 1.75;
/// The most seeds a widened search uses (before `fallback_seeds`): at ~25 ms a seed on two
/// cores, about 1.5 s of coarse scoring.
pub const MAX_WIDENED_SEEDS: usize = 60;

/// The largest horizontal accuracy accepted (metres): beyond it a fix says nothing a map could use.
pub const MAX_HORIZONTAL_M: f64 = 100_000.0;
/// The largest heading accuracy accepted (degrees; 360 or 180 can stand for "no compass").
pub const MAX_HEADING_DEG: f64 = 360.0;

impl PriorAccuracy {
    /// Errors unless both figures are finite, ≥ 0 and at most [`MAX_HORIZONTAL_M`] /
    /// [`MAX_HEADING_DEG`].
    pub fn validate(&self) -> Result<()> {
        for (name, v, max) in [("horizontal_m", self.horizontal_m, MAX_HORIZONTAL_M), ("heading_deg", self.heading_deg, MAX_HEADING_DEG)] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(Error::invalid(format!("prior accuracy {name} must be finite, ≥ 0 and ≤ {max}, got {v}")));
            }
        }
        Ok(())
    }
}

impl LocalizerConfig {
    /// This configuration with its seed region widened to `acc` (see [`PriorAccuracy`]):
    /// radius `max(seeds.radius_m, 1.25 · horizontal_m)`, yaw half-range
    /// `max(seeds.yaw_range_deg, 1.75 · heading_deg)` (at most 180°), the seed count scaled by
    /// the growth of both (seeds spread over position and heading together; at most
    /// [`MAX_WIDENED_SEEDS`], never fewer than configured), and the jump limits
    /// (`max_center_jump_m`, `max_yaw_jump_deg`) grown by twice the radius and by the yaw
    /// range added. An accuracy within the configured region returns the configuration as is.
    pub fn widened_for(&self, acc: &PriorAccuracy) -> Result<LocalizerConfig> {
        acc.validate()?;
        // The count arithmetic below needs the configured count within its caps.
        self.validate()?;
        let mut c = self.clone();
        let s = &self.seeds;
        let radius = s.radius_m.max(RADIUS_PER_HORIZONTAL * acc.horizontal_m);
        let yaw = s.yaw_range_deg.max((YAW_PER_HEADING * acc.heading_deg).min(180.0));
        // Growth factors; a zero-sized configured range counts as growing from 1 m / 1°
        // (a fixed-position or fixed-heading configuration given an accuracy).
        let grow = |new: f64, old: f64| if new > old { new / old.max(1.0) } else { 1.0 };
        let factor = grow(radius, s.radius_m) * grow(yaw, s.yaw_range_deg);
        if factor > 1.0 {
            let limit = MAX_WIDENED_SEEDS.max(s.count).min(MAX_SEEDS);
            c.seeds.count = ((s.count as f64 * factor).ceil() as usize).clamp(s.count, limit);
        }
        c.max_center_jump_m += 2.0 * (radius - s.radius_m);
        c.max_yaw_jump_deg += yaw - s.yaw_range_deg;
        c.seeds.radius_m = radius;
        c.seeds.yaw_range_deg = yaw;
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accuracy_within_the_profile_changes_nothing() {
        let p = LocalizerConfig::phone();
        for acc in [PriorAccuracy { horizontal_m: 0.0, heading_deg: 0.0 }, PriorAccuracy { horizontal_m: 4.0, heading_deg: 30.0 }] {
            assert_eq!(p.widened_for(&acc).unwrap(), p);
        }
    }

    #[test]
    fn a_poor_fix_widens_the_region_and_the_seed_count() {
        let p = LocalizerConfig::phone();
        // A 68 % radius of 8 m and a 52° heading σ (uniform ±90°): 10 m, ±91°.
        let c = p.widened_for(&PriorAccuracy { horizontal_m: 8.0, heading_deg: 52.0 }).unwrap();
        assert!((c.seeds.radius_m - 10.0).abs() < 1e-12);
        assert!((c.seeds.yaw_range_deg - 91.0).abs() < 1e-12);
        // 15 · (10 / 5) · (91 / 60) = 45.5 → 46.
        assert_eq!(c.seeds.count, 46);
        assert!((c.max_center_jump_m - (p.max_center_jump_m + 10.0)).abs() < 1e-12);
        assert!((c.max_yaw_jump_deg - (p.max_yaw_jump_deg + 31.0)).abs() < 1e-12);
        // Only the heading: the count grows with it alone.
        let h = p.widened_for(&PriorAccuracy { horizontal_m: 0.0, heading_deg: 60.0 }).unwrap();
        assert_eq!((h.seeds.radius_m, h.seeds.yaw_range_deg, h.seeds.count), (5.0, 105.0, 27));
        // Very poor: the yaw range stops at 180° and the count at the cap.
        let w = p.widened_for(&PriorAccuracy { horizontal_m: 100.0, heading_deg: 200.0 }).unwrap();
        assert_eq!((w.seeds.yaw_range_deg, w.seeds.count), (180.0, MAX_WIDENED_SEEDS));
        let w = p.widened_for(&PriorAccuracy { horizontal_m: MAX_HORIZONTAL_M, heading_deg: MAX_HEADING_DEG }).unwrap();
        assert_eq!((w.seeds.yaw_range_deg, w.seeds.count), (180.0, MAX_WIDENED_SEEDS));
        // A configuration with more seeds than the cap keeps them.
        let mut many = p.clone();
        many.seeds.count = 80;
        assert_eq!(many.widened_for(&PriorAccuracy { horizontal_m: 20.0, heading_deg: 0.0 }).unwrap().seeds.count, 80);
        // A configured yaw range beyond 180° is kept, not narrowed to the cap.
        let mut round = p.clone();
        round.seeds.yaw_range_deg = 200.0;
        round.max_yaw_jump_deg = 230.0;
        let r = round.widened_for(&PriorAccuracy { horizontal_m: 0.0, heading_deg: 150.0 }).unwrap();
        assert_eq!((r.seeds.yaw_range_deg, r.max_yaw_jump_deg, r.seeds.count), (200.0, 230.0, 15));
    }

    #[test]
    fn a_zero_range_grows_from_one_unit() {
        let mut p = LocalizerConfig::phone();
        p.seeds.radius_m = 0.0;
        let c = p.widened_for(&PriorAccuracy { horizontal_m: 2.0, heading_deg: 0.0 }).unwrap();
        assert_eq!((c.seeds.radius_m, c.seeds.count), (2.5, 38));
    }

    #[test]
    fn bad_accuracy_is_an_error() {
        let p = LocalizerConfig::phone();
        // An invalid configuration is refused before its count is scaled (no overflow, no panic).
        let mut huge = p.clone();
        huge.seeds.count = usize::MAX;
        assert!(huge.widened_for(&PriorAccuracy { horizontal_m: 50.0, heading_deg: 90.0 }).is_err());
        for (h, d) in [(f64::NAN, 0.0), (0.0, f64::INFINITY), (-1.0, 10.0), (3.0, -0.5), (1.7e308, 0.0), (1e5 + 1.0, 0.0), (1.0, 361.0)] {
            let e = p.widened_for(&PriorAccuracy { horizontal_m: h, heading_deg: d }).unwrap_err();
            assert!(e.to_string().contains("prior accuracy"), "{e}");
        }
    }
}
