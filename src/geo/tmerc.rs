//! Transverse Mercator (UTM, Gauss–Krüger) by Krüger's series in the third flattening `n`,
//! to order n⁶, as in Karney, "Transverse Mercator with an accuracy of a few nanometers"
//! (J. Geodesy 85, 2011) and PROJ's default `tmerc` algorithm (Poder/Engsager).
//!
//! The truncation error of the order-6 series is below 5 nm within 4000 km of the central
//! meridian, so the only error left at zone scale is rounding (~1e-9 m).
//! Output is easting/northing (x east, y north), whatever axis order the EPSG definition lists.

use super::ellipsoid::Ellipsoid;
use crate::error::{Error, Result};

/// Transverse Mercator projection parameters plus the precomputed series.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransverseMercator {
    ellipsoid: Ellipsoid,
    /// Central meridian, degrees east.
    pub lon0_deg: f64,
    /// Latitude of origin, degrees.
    pub lat0_deg: f64,
    /// Scale on the central meridian.
    pub k0: f64,
    /// False easting, metres.
    pub false_easting_m: f64,
    /// False northing, metres.
    pub false_northing_m: f64,
    /// Rectifying radius A = a/(1+n)·(1 + n²/4 + n⁴/64 + n⁶/256).
    a_rect: f64,
    alpha: [f64; 6],
    beta: [f64; 6],
    /// Northing of the latitude of origin on the central meridian, before k0·A scaling.
    xi0: f64,
    e: f64,
}

/// Karney 2011 eq. (35): forward series coefficients α₁…α₆.
fn alpha_coeffs(n: f64) -> [f64; 6] {
    let n2 = n * n;
    let n3 = n2 * n;
    let n4 = n3 * n;
    let n5 = n4 * n;
    let n6 = n5 * n;
    [
        n / 2.0 - 2.0 * n2 / 3.0 + 5.0 * n3 / 16.0 + 41.0 * n4 / 180.0 - 127.0 * n5 / 288.0 + 7891.0 * n6 / 37800.0,
        13.0 * n2 / 48.0 - 3.0 * n3 / 5.0 + 557.0 * n4 / 1440.0 + 281.0 * n5 / 630.0 - 1983433.0 * n6 / 1935360.0,
        61.0 * n3 / 240.0 - 103.0 * n4 / 140.0 + 15061.0 * n5 / 26880.0 + 167603.0 * n6 / 181440.0,
        49561.0 * n4 / 161280.0 - 179.0 * n5 / 168.0 + 6601661.0 * n6 / 7257600.0,
        34729.0 * n5 / 80640.0 - 3418889.0 * n6 / 1995840.0,
        212378941.0 * n6 / 319334400.0,
    ]
}

/// Karney 2011 eq. (36): inverse series coefficients β₁…β₆.
fn beta_coeffs(n: f64) -> [f64; 6] {
    let n2 = n * n;
    let n3 = n2 * n;
    let n4 = n3 * n;
    let n5 = n4 * n;
    let n6 = n5 * n;
    [
        n / 2.0 - 2.0 * n2 / 3.0 + 37.0 * n3 / 96.0 - n4 / 360.0 - 81.0 * n5 / 512.0 + 96199.0 * n6 / 604800.0,
        n2 / 48.0 + n3 / 15.0 - 437.0 * n4 / 1440.0 + 46.0 * n5 / 105.0 - 1118711.0 * n6 / 3870720.0,
        17.0 * n3 / 480.0 - 37.0 * n4 / 840.0 - 209.0 * n5 / 4480.0 + 5569.0 * n6 / 90720.0,
        4397.0 * n4 / 161280.0 - 11.0 * n5 / 504.0 - 830251.0 * n6 / 7257600.0,
        4583.0 * n5 / 161280.0 - 108847.0 * n6 / 3991680.0,
        20648693.0 * n6 / 638668800.0,
    ]
}

/// `e·atanh(e·x)`.
fn eatanhe(x: f64, e: f64) -> f64 {
    e * (e * x).atanh()
}

/// tan of the conformal latitude from tan of the geodetic latitude (Karney 2011 eq. 7–9).
fn taupf(tau: f64, e: f64) -> f64 {
    let tau1 = 1.0f64.hypot(tau);
    let sig = eatanhe(tau / tau1, e).sinh();
    1.0f64.hypot(sig) * tau - sig * tau1
}

/// Inverse of [`taupf`] by Newton's method (Karney 2011 eq. 19–21); 2–3 steps reach full precision.
fn tauf(taup: f64, e: f64) -> f64 {
    let e2m = 1.0 - e * e;
    let mut tau = if taup.abs() > 70.0 {
        taup * eatanhe(1.0, e).exp()
    } else {
        taup / e2m
    };
    let stol = f64::EPSILON.sqrt() / 10.0 * taup.abs().max(1.0);
    for _ in 0..8 {
        let taupa = taupf(tau, e);
        let dtau = (taup - taupa) * (1.0 + e2m * tau * tau) / (e2m * 1.0f64.hypot(tau) * 1.0f64.hypot(taupa));
        tau += dtau;
        if !(dtau.abs() >= stol) {
            break;
        }
    }
    tau
}

/// Longitude difference `lon − lon0` wrapped to (−180, 180].
pub(super) fn ang_diff_deg(lon0: f64, lon: f64) -> f64 {
    let mut d = (lon - lon0) % 360.0;
    if d > 180.0 {
        d -= 360.0;
    } else if d <= -180.0 {
        d += 360.0;
    }
    d
}

impl TransverseMercator {
    /// A Transverse Mercator projection. `k0` in (0, 2], |lat0| < 90°, all values finite.
    pub fn new(
        ellipsoid: Ellipsoid,
        lon0_deg: f64,
        lat0_deg: f64,
        k0: f64,
        false_easting_m: f64,
        false_northing_m: f64,
    ) -> Result<Self> {
        crate::error::ensure_finite(
            "transverse Mercator parameters",
            &[
                lon0_deg,
                lat0_deg,
                k0,
                false_easting_m,
                false_northing_m,
                ellipsoid.a_m,
                ellipsoid.f,
            ],
        )?;
        Ellipsoid::new(ellipsoid.a_m, ellipsoid.f)?;
        if !(k0 > 0.0 && k0 <= 2.0) || lat0_deg.abs() >= 90.0 || lon0_deg.abs() > 360.0 {
            return Err(Error::invalid(format!(
                "transverse Mercator k0 = {k0}, lat0 = {lat0_deg}°, lon0 = {lon0_deg}°: need 0 < k0 ≤ 2, |lat0| < 90°, |lon0| ≤ 360°"
            )));
        }
        let n = ellipsoid.n();
        let n2 = n * n;
        let a_rect = ellipsoid.a_m / (1.0 + n) * (1.0 + n2 / 4.0 + n2 * n2 / 64.0 + n2 * n2 * n2 / 256.0);
        let mut tm = TransverseMercator {
            ellipsoid,
            lon0_deg,
            lat0_deg,
            k0,
            false_easting_m,
            false_northing_m,
            a_rect,
            alpha: alpha_coeffs(n),
            beta: beta_coeffs(n),
            xi0: 0.0,
            e: ellipsoid.e2().sqrt(),
        };
        if lat0_deg != 0.0 {
            tm.xi0 = tm.xi_eta(lat0_deg, 0.0).0;
        }
        Ok(tm)
    }

    /// UTM zone `zone` (1…60), north or south, on `ellipsoid` (WGS84 for EPSG 326xx/327xx).
    pub fn utm(ellipsoid: Ellipsoid, zone: u32, north: bool) -> Result<Self> {
        if !(1..=60).contains(&zone) {
            return Err(Error::invalid(format!("UTM zone {zone} is outside 1…60")));
        }
        let lon0 = 6.0 * zone as f64 - 183.0;
        TransverseMercator::new(
            ellipsoid,
            lon0,
            0.0,
            0.9996,
            500_000.0,
            if north { 0.0 } else { 10_000_000.0 },
        )
    }

    /// A Gauss–Krüger grid: scale 1 on the central meridian, origin on the equator.
    pub fn gauss_kruger(ellipsoid: Ellipsoid, lon0_deg: f64, false_easting_m: f64) -> Result<Self> {
        TransverseMercator::new(ellipsoid, lon0_deg, 0.0, 1.0, false_easting_m, 0.0)
    }

    /// The ellipsoid.
    pub fn ellipsoid(&self) -> Ellipsoid {
        self.ellipsoid
    }

    fn check_lat_lon(&self, lat_deg: f64, lon_deg: f64) -> Result<f64> {
        crate::error::ensure_finite("latitude/longitude", &[lat_deg, lon_deg])?;
        if lat_deg.abs() > 90.0 || lon_deg.abs() > 360.0 {
            return Err(Error::invalid(format!(
                "latitude {lat_deg}°, longitude {lon_deg}° out of range"
            )));
        }
        let dlon = ang_diff_deg(self.lon0_deg, lon_deg);
        // The projection is singular 90° from the central meridian; beyond ~60° it is useless anyway.
        if dlon.abs() > 80.0 {
            return Err(Error::invalid(format!(
                "longitude {lon_deg}° is {dlon}° from the central meridian {}°: transverse Mercator needs < 80°",
                self.lon0_deg
            )));
        }
        Ok(dlon)
    }

    /// Gauss–Schreiber (ξ', η') then Krüger's series → (ξ, η); also returns (ξ', η', τ').
    fn xi_eta(&self, lat_deg: f64, dlon_deg: f64) -> (f64, f64, f64, f64, f64) {
        let lam = dlon_deg.to_radians();
        let (sl, cl) = lam.sin_cos();
        let (xip, etap, taup) = if lat_deg.abs() == 90.0 {
            (
                lat_deg.signum() * std::f64::consts::FRAC_PI_2,
                0.0,
                f64::INFINITY * lat_deg.signum(),
            )
        } else {
            let taup = taupf(lat_deg.to_radians().tan(), self.e);
            (taup.atan2(cl), (sl / taup.hypot(cl)).asinh(), taup)
        };
        let (mut xi, mut eta) = (xip, etap);
        for (j, a) in self.alpha.iter().enumerate() {
            let k = 2.0 * (j + 1) as f64;
            xi += a * (k * xip).sin() * (k * etap).cosh();
            eta += a * (k * xip).cos() * (k * etap).sinh();
        }
        (xi, eta, xip, etap, taup)
    }

    /// Geodetic (lat, lon) in degrees → (easting, northing) in metres.
    pub fn forward(&self, lat_deg: f64, lon_deg: f64) -> Result<(f64, f64)> {
        let dlon = self.check_lat_lon(lat_deg, lon_deg)?;
        let (xi, eta, ..) = self.xi_eta(lat_deg, dlon);
        let ka = self.k0 * self.a_rect;
        Ok((
            self.false_easting_m + ka * eta,
            self.false_northing_m + ka * (xi - self.xi0),
        ))
    }

    /// (easting, northing) in metres → geodetic (lat, lon) in degrees, lon in (−180, 180].
    pub fn inverse(&self, easting_m: f64, northing_m: f64) -> Result<(f64, f64)> {
        crate::error::ensure_finite("easting/northing", &[easting_m, northing_m])?;
        let ka = self.k0 * self.a_rect;
        let xi = (northing_m - self.false_northing_m) / ka + self.xi0;
        let eta = (easting_m - self.false_easting_m) / ka;
        // ξ ∈ [−π/2, π/2] covers pole to pole; |η| ≤ 2.5 is ~80° from the central meridian.
        if !(xi.abs() <= std::f64::consts::FRAC_PI_2 + 1e-9 && eta.abs() <= 2.5) {
            return Err(Error::invalid(format!(
                "easting {easting_m} m, northing {northing_m} m is outside the projection's domain"
            )));
        }
        let (mut xip, mut etap) = (xi, eta);
        for (j, b) in self.beta.iter().enumerate() {
            let k = 2.0 * (j + 1) as f64;
            xip -= b * (k * xi).sin() * (k * eta).cosh();
            etap -= b * (k * xi).cos() * (k * eta).sinh();
        }
        let s = etap.sinh();
        let c = xip.cos().max(0.0);
        let r = s.hypot(c);
        let (lat, lam) = if r != 0.0 {
            let taup = xip.sin() / r;
            (tauf(taup, self.e).atan(), s.atan2(c))
        } else {
            (xip.signum() * std::f64::consts::FRAC_PI_2, 0.0)
        };
        let mut lon = self.lon0_deg + lam.to_degrees();
        lon = ang_diff_deg(0.0, lon);
        Ok((lat.to_degrees(), lon))
    }

    /// Meridian convergence γ in degrees at (lat, lon): the angle from true north to grid north,
    /// clockwise positive (as PROJ's `meridian_convergence` and GeographicLib's `gamma`). So a
    /// direction with true bearing β has grid bearing β − γ. Positive east of the central meridian
    /// in the northern hemisphere.
    pub fn convergence_deg(&self, lat_deg: f64, lon_deg: f64) -> Result<f64> {
        Ok(self.convergence_and_scale(lat_deg, lon_deg)?.0)
    }

    /// Point scale factor k at (lat, lon) (grid distance / ellipsoid distance).
    pub fn scale(&self, lat_deg: f64, lon_deg: f64) -> Result<f64> {
        Ok(self.convergence_and_scale(lat_deg, lon_deg)?.1)
    }

    /// (γ in degrees, k): Karney 2011 eq. (10)–(12) and (26)–(28), the Gauss–Schreiber values
    /// times the derivative of Krüger's series.
    pub fn convergence_and_scale(&self, lat_deg: f64, lon_deg: f64) -> Result<(f64, f64)> {
        let dlon = self.check_lat_lon(lat_deg, lon_deg)?;
        if lat_deg.abs() == 90.0 {
            // At a pole the convergence is the longitude difference (grid north points along the
            // central meridian); the scale is the limit of the expression below.
            // τ'/τ → exp(−e·atanh e) at the pole, and the series derivative is 1 + Σ 2jα_j (−1)^j.
            let e2m = 1.0 - self.e * self.e;
            let mut yp = 1.0;
            for (j, a) in self.alpha.iter().enumerate() {
                let m = (j + 1) as f64;
                yp += 2.0 * m * a * if (j + 1) % 2 == 0 { 1.0 } else { -1.0 };
            }
            let k = self.k0 * self.a_rect / self.ellipsoid.a_m * e2m.sqrt() * eatanhe(1.0, self.e).exp() * yp.abs();
            return Ok((lat_deg.signum() * dlon, k));
        }
        let (_, _, xip, etap, taup) = self.xi_eta(lat_deg, dlon);
        let lam = dlon.to_radians();
        let (sl, cl) = lam.sin_cos();
        let tau = lat_deg.to_radians().tan();
        let mut gamma = (sl * taup).atan2(cl * 1.0f64.hypot(taup));
        let e2 = self.e * self.e;
        let cphi = lat_deg.to_radians().cos();
        let mut k = ((1.0 - e2) + e2 * cphi * cphi).sqrt() * 1.0f64.hypot(tau) / taup.hypot(cl);
        // dζ/dζ' = 1 + Σ 2jα_j cos(2jζ'), ζ' = ξ' + iη': real part yp, imaginary part zp.
        let (mut yp, mut zp) = (1.0, 0.0);
        for (j, a) in self.alpha.iter().enumerate() {
            let m = 2.0 * (j + 1) as f64;
            yp += m * a * (m * xip).cos() * (m * etap).cosh();
            zp -= m * a * (m * xip).sin() * (m * etap).sinh();
        }
        gamma -= zp.atan2(yp);
        k *= self.k0 * self.a_rect / self.ellipsoid.a_m * yp.hypot(zp);
        Ok((gamma.to_degrees(), k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn central_meridian_and_equator() {
        let tm = TransverseMercator::utm(Ellipsoid::WGS84, 50, true).unwrap();
        let (e, n) = tm.forward(0.0, 117.0).unwrap();
        assert!((e - 500_000.0).abs() < 1e-9 && n.abs() < 1e-9);
        // Meridian distance to 45°N on WGS84 is 4 984 944.378 m (GeographicLib), times k0.
        let (e, n) = tm.forward(45.0, 117.0).unwrap();
        assert!((e - 500_000.0).abs() < 1e-9);
        assert!((n - 0.9996 * 4_984_944.377_857_8).abs() < 1e-3, "{n}");
    }

    #[test]
    fn round_trip_and_convergence_by_finite_differences() {
        let tm = TransverseMercator::gauss_kruger(Ellipsoid::CGCS2000, 114.0, 500_000.0).unwrap();
        for &(lat, lon) in &[
            (30.0, 112.5),
            (22.3, 115.9),
            (-33.0, 111.0),
            (60.0, 118.0),
            (0.0, 116.0),
        ] {
            let (e, n) = tm.forward(lat, lon).unwrap();
            let (la, lo) = tm.inverse(e, n).unwrap();
            assert!(
                (la - lat).abs() < 1e-11 && (lo - lon).abs() < 1e-11,
                "{lat},{lon} -> {la},{lo}"
            );
            // A small step due true north, seen in the grid: its grid bearing is −γ.
            let d = 1e-6;
            let (e2, n2) = tm.forward(lat + d, lon).unwrap();
            let bearing = (e2 - e).atan2(n2 - n).to_degrees();
            let (g, k) = tm.convergence_and_scale(lat, lon).unwrap();
            assert!((bearing + g).abs() < 1e-6, "{bearing} vs {g}");
            // Scale: grid distance over the meridian arc length of the step.
            let (e3, n3) = tm.forward(lat, lon + d).unwrap();
            let ell = tm.ellipsoid();
            let p = ell.prime_vertical_radius(lat.to_radians()) * lat.to_radians().cos() * d.to_radians();
            assert!((((e3 - e).hypot(n3 - n)) / p - k).abs() < 1e-6, "k {k}");
        }
    }

    #[test]
    fn lat0_and_bad_input() {
        let tm = TransverseMercator::new(Ellipsoid::WGS84, 10.0, 40.0, 1.0, 0.0, 0.0).unwrap();
        let (e, n) = tm.forward(40.0, 10.0).unwrap();
        assert!(e.abs() < 1e-9 && n.abs() < 1e-9);
        assert!(tm.forward(f64::NAN, 10.0).is_err());
        assert!(tm.forward(91.0, 10.0).is_err());
        assert!(tm.forward(10.0, 100.0).is_err());
        assert!(tm.inverse(f64::INFINITY, 0.0).is_err());
        assert!(tm.inverse(0.0, 1e9).is_err());
        assert!(TransverseMercator::new(Ellipsoid::WGS84, 10.0, 0.0, 0.0, 0.0, 0.0).is_err());
        assert!(TransverseMercator::utm(Ellipsoid::WGS84, 61, true).is_err());
    }
}
