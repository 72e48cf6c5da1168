//! Plane geometry of the factory floor, shared by the simulator, the
//! planners, the bridge and the observation encoder.
//!
//! Coordinates are metres in the inspection area `[0, L] × [0, L]`; `x` east,
//! `y` north. All functions are total: degenerate inputs (zero-length
//! segments, empty rectangles) give a defined answer, never a panic.

/// A point or a vector in the plane, `[x, y]` in metres (or m/s).
pub type Vec2 = [f32; 2];

/// Squared Euclidean length of `a − b`.
#[inline]
pub fn dist2(a: Vec2, b: Vec2) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    dx * dx + dy * dy
}

/// Euclidean length of `a − b`.
#[inline]
pub fn dist(a: Vec2, b: Vec2) -> f32 {
    libm::sqrtf(dist2(a, b))
}

/// An axis-aligned rectangle `[x0, x1] × [y0, y1]`: a restricted
/// (high-voltage) zone. The rectangle is closed: its boundary is part of the
/// zone, so a UAV that never touches a zone is strictly outside it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    /// West edge (m).
    pub x0: f32,
    /// South edge (m).
    pub y0: f32,
    /// East edge (m), `x1 ≥ x0`.
    pub x1: f32,
    /// North edge (m), `y1 ≥ y0`.
    pub y1: f32,
}

impl Rect {
    /// A rectangle from two opposite corners in any order.
    pub fn from_corners(a: Vec2, b: Vec2) -> Self {
        Rect {
            x0: a[0].min(b[0]),
            y0: a[1].min(b[1]),
            x1: a[0].max(b[0]),
            y1: a[1].max(b[1]),
        }
    }

    /// The rectangle grown by `m` metres on every side.
    pub fn inflate(&self, m: f32) -> Self {
        Rect {
            x0: self.x0 - m,
            y0: self.y0 - m,
            x1: self.x1 + m,
            y1: self.y1 + m,
        }
    }

    /// Area in m².
    pub fn area(&self) -> f32 {
        (self.x1 - self.x0).max(0.0) * (self.y1 - self.y0).max(0.0)
    }

    /// Whether `p` lies in the closed rectangle.
    #[inline]
    pub fn contains(&self, p: Vec2) -> bool {
        p[0] >= self.x0 && p[0] <= self.x1 && p[1] >= self.y0 && p[1] <= self.y1
    }

    /// The point of the rectangle nearest to `p` (`p` itself when inside).
    #[inline]
    pub fn nearest_point(&self, p: Vec2) -> Vec2 {
        [p[0].clamp(self.x0, self.x1), p[1].clamp(self.y0, self.y1)]
    }

    /// The four corners, counter-clockwise from south-west.
    pub fn corners(&self) -> [Vec2; 4] {
        [
            [self.x0, self.y0],
            [self.x1, self.y0],
            [self.x1, self.y1],
            [self.x0, self.y1],
        ]
    }

    /// Whether the closed segment `a → b` meets the closed rectangle
    /// (Liang–Barsky clipping).
    #[inline]
    pub fn hits_segment(&self, a: Vec2, b: Vec2) -> bool {
        // Cheap rejection on the segment's bounding box first: most moves
        // are nowhere near most zones.
        // (`|`, not `||`: one predictable branch instead of four.)
        let outside = (a[0].max(b[0]) < self.x0)
            | (a[0].min(b[0]) > self.x1)
            | (a[1].max(b[1]) < self.y0)
            | (a[1].min(b[1]) > self.y1);
        if outside {
            return false;
        }
        let d = [b[0] - a[0], b[1] - a[1]];
        let mut t0 = 0.0f32;
        let mut t1 = 1.0f32;
        // Each pair is (p, q) of the inequality t·p ≤ q.
        let tests = [
            (-d[0], a[0] - self.x0),
            (d[0], self.x1 - a[0]),
            (-d[1], a[1] - self.y0),
            (d[1], self.y1 - a[1]),
        ];
        for (p, q) in tests {
            if p == 0.0 {
                if q < 0.0 {
                    return false;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    if r > t1 {
                        return false;
                    }
                    if r > t0 {
                        t0 = r;
                    }
                } else {
                    if r < t0 {
                        return false;
                    }
                    if r < t1 {
                        t1 = r;
                    }
                }
            }
        }
        t0 <= t1
    }

    /// Whether the segment `a → b` passes through the open interior of the
    /// rectangle (grazing an edge or a corner does not count). Used by path
    /// planners that route along zone boundaries.
    pub fn cuts_interior(&self, a: Vec2, b: Vec2) -> bool {
        let eps = 1e-3;
        let inner = Rect {
            x0: self.x0 + eps,
            y0: self.y0 + eps,
            x1: self.x1 - eps,
            y1: self.y1 - eps,
        };
        inner.x0 < inner.x1 && inner.y0 < inner.y1 && inner.hits_segment(a, b)
    }
}

/// Where the segment `a → b` crosses the segment `c → d`: the parameter
/// `s ∈ [0, 1]` along `a → b`, or `None` when they do not meet (parallel and
/// collinear segments count as not crossing).
pub fn segment_crossing(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> Option<f32> {
    let r = [b[0] - a[0], b[1] - a[1]];
    let s = [d[0] - c[0], d[1] - c[1]];
    let denom = r[0] * s[1] - r[1] * s[0];
    if denom == 0.0 {
        return None;
    }
    let ac = [c[0] - a[0], c[1] - a[1]];
    let t = (ac[0] * s[1] - ac[1] * s[0]) / denom;
    let u = (ac[0] * r[1] - ac[1] * r[0]) / denom;
    if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
        Some(t)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_against_rectangle() {
        let r = Rect::from_corners([10.0, 10.0], [20.0, 20.0]);
        assert!(r.hits_segment([0.0, 15.0], [30.0, 15.0]));
        assert!(r.hits_segment([15.0, 15.0], [15.0, 15.0]));
        assert!(!r.hits_segment([0.0, 0.0], [5.0, 30.0]));
        assert!(
            r.hits_segment([0.0, 10.0], [30.0, 10.0]),
            "edges are part of the zone"
        );
        assert!(
            !r.cuts_interior([0.0, 10.0], [30.0, 10.0]),
            "grazing is not cutting"
        );
        assert!(!r.hits_segment([21.0, 0.0], [21.0, 30.0]));
        assert!(r.hits_segment([0.0, 29.0], [29.0, 0.0]));
    }

    #[test]
    fn crossing_parameter() {
        let s = segment_crossing([0.0, 0.0], [10.0, 0.0], [4.0, -1.0], [4.0, 1.0]);
        assert_eq!(s, Some(0.4));
        assert_eq!(
            segment_crossing([0.0, 0.0], [10.0, 0.0], [0.0, 1.0], [10.0, 1.0]),
            None
        );
        assert_eq!(
            segment_crossing([0.0, 0.0], [3.0, 0.0], [4.0, -1.0], [4.0, 1.0]),
            None
        );
    }

    #[test]
    fn nearest_point_clamps() {
        let r = Rect::from_corners([10.0, 10.0], [20.0, 20.0]);
        assert_eq!(r.nearest_point([0.0, 15.0]), [10.0, 15.0]);
        assert_eq!(r.nearest_point([25.0, 25.0]), [20.0, 20.0]);
        assert_eq!(r.nearest_point([12.0, 13.0]), [12.0, 13.0]);
    }
}
