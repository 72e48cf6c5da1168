//! Where the mission is on Earth: the geodetic anchor of the area, and the
//! conversions between latitude/longitude, a vehicle's local NED frame and
//! the mission frame (`x`, `y` in metres from the area's south-west
//! corner).
//!
//! Geodetic positions go to and from the anchor's local east-north-up
//! tangent plane on the WGS-84 ellipsoid through ECEF (the `map_3d`
//! crate), the frame PX4's and ArduPilot's local NED is (with north and
//! east swapped and up negated) for areas of this size.

use map_3d::{enu2geodetic, geodetic2enu, Ellipsoid};
use serde::Serialize;
use swarmpilot_runtime::Vec2;

/// The mission area on Earth: its south-west corner (the mission frame's
/// origin) and its rotation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Anchor {
    /// Latitude of the area's south-west corner (degrees).
    pub lat_deg: f64,
    /// Its longitude (degrees).
    pub lon_deg: f64,
    /// Its altitude above mean sea level (m): the ground the vehicles
    /// take off from.
    pub alt_m: f64,
    /// Compass bearing of the area's `y` axis, clockwise from true north
    /// (degrees); 0: `y` is north and `x` east.
    pub rotation_deg: f64,
}

impl Default for Anchor {
    /// PX4's default SITL home (Zürich), unrotated, so ground stations
    /// show a map.
    fn default() -> Self {
        Anchor {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
            rotation_deg: 0.0,
        }
    }
}

impl Anchor {
    /// Parses `LAT,LON,ALT[,ROTATION]` (degrees, metres AMSL, degrees).
    pub fn parse(s: &str) -> Result<Self, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("{s:?}: expected LAT,LON,ALT[,ROTATION] in degrees and metres"))?;
        let ok = matches!(v.len(), 3 | 4)
            && v.iter().all(|x| x.is_finite())
            && v[0].abs() <= 89.0
            && v[1].abs() <= 180.0;
        if !ok {
            return Err(format!(
                "{s:?}: expected LAT,LON,ALT[,ROTATION] with |LAT| ≤ 89 and |LON| ≤ 180"
            ));
        }
        Ok(Anchor {
            lat_deg: v[0],
            lon_deg: v[1],
            alt_m: v[2],
            rotation_deg: v.get(3).copied().unwrap_or(0.0),
        })
    }

    /// `[east, north]` (m) of a geodetic position at the anchor's
    /// altitude, in the anchor's tangent plane.
    pub fn enu_of(&self, lat_deg: f64, lon_deg: f64) -> [f64; 2] {
        let (e, n, _) = geodetic2enu(
            lat_deg.to_radians(),
            lon_deg.to_radians(),
            self.alt_m,
            self.lat_deg.to_radians(),
            self.lon_deg.to_radians(),
            self.alt_m,
            Ellipsoid::WGS84,
        );
        [e, n]
    }

    /// Latitude and longitude (degrees) of `[east, north]` metres from the
    /// anchor in its tangent plane.
    pub fn geodetic_of(&self, en: [f64; 2]) -> (f64, f64) {
        let (lat, lon, _) = enu2geodetic(
            en[0],
            en[1],
            0.0,
            self.lat_deg.to_radians(),
            self.lon_deg.to_radians(),
            self.alt_m,
            Ellipsoid::WGS84,
        );
        (lat.to_degrees(), lon.to_degrees())
    }

    /// A mission-frame vector (a position from the area's corner, or a
    /// velocity) as `[east, north]`.
    pub fn mission_to_enu(&self, v: Vec2) -> [f64; 2] {
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        let (x, y) = (f64::from(v[0]), f64::from(v[1]));
        [x * c + y * s, -x * s + y * c]
    }

    /// An `[east, north]` vector in the mission frame (the inverse of
    /// [`Anchor::mission_to_enu`]).
    pub fn enu_to_mission(&self, en: [f64; 2]) -> Vec2 {
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        [
            (en[0] * c - en[1] * s) as f32,
            (en[0] * s + en[1] * c) as f32,
        ]
    }

    /// Latitude and longitude of a mission-frame position.
    pub fn geodetic_of_mission(&self, p: Vec2) -> (f64, f64) {
        self.geodetic_of(self.mission_to_enu(p))
    }

    /// The mission-frame position of a geodetic one.
    pub fn mission_of_geodetic(&self, lat_deg: f64, lon_deg: f64) -> Vec2 {
        self.enu_to_mission(self.enu_of(lat_deg, lon_deg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_round_trip_and_rotate() {
        for rot in [0.0, 30.0, 90.0, -135.0] {
            let a = Anchor {
                rotation_deg: rot,
                ..Anchor::default()
            };
            for p in [[0.0f32, 0.0], [100.0, 0.0], [37.5, 81.25]] {
                let (lat, lon) = a.geodetic_of_mission(p);
                let back = a.mission_of_geodetic(lat, lon);
                assert!((back[0] - p[0]).abs() < 1e-3 && (back[1] - p[1]).abs() < 1e-3);
            }
        }
        // Unrotated: x is east, y north; at 47.4° N, 1e-5° of latitude is
        // 1.1124 m on WGS-84 (the meridian's radius of curvature there), and
        // 1e-5° of longitude 0.7550 m (the parallel's radius).
        let a = Anchor::default();
        let en = a.enu_of(a.lat_deg + 1e-5, a.lon_deg);
        assert!(
            en[0].abs() < 1e-6 && (en[1] - 1.1124).abs() < 1e-3,
            "{en:?}"
        );
        let en = a.enu_of(a.lat_deg, a.lon_deg + 1e-5);
        assert!(
            (en[0] - 0.7550).abs() < 1e-3 && en[1].abs() < 1e-6,
            "{en:?}"
        );
        // Rotated by 90°: the area's y axis points east.
        let r = Anchor {
            rotation_deg: 90.0,
            ..a
        };
        let en = r.mission_to_enu([0.0, 10.0]);
        assert!((en[0] - 10.0).abs() < 1e-9 && en[1].abs() < 1e-9);
        let en = r.mission_to_enu([10.0, 0.0]);
        assert!(
            en[0].abs() < 1e-9 && (en[1] + 10.0).abs() < 1e-9,
            "x points south"
        );
    }

    #[test]
    fn anchors_parse_or_say_why_not() {
        let a = Anchor::parse("47.1, 8.5, 400").unwrap();
        assert_eq!(
            (a.lat_deg, a.lon_deg, a.alt_m, a.rotation_deg),
            (47.1, 8.5, 400.0, 0.0)
        );
        assert_eq!(Anchor::parse("1,2,3,45").unwrap().rotation_deg, 45.0);
        for bad in [
            "",
            "1,2",
            "a,b,c",
            "91,0,0",
            "0,181,0",
            "1,2,3,4,5",
            "1,2,inf",
        ] {
            assert!(Anchor::parse(bad).is_err(), "{bad}");
        }
    }
}
