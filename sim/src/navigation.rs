//! Flying around the restricted zones: shortest zone-free paths on the
//! visibility graph of the zones' corners. The planners use it, and so does
//! the flying code (the bridge's way home, the SITL's lenient RTL).

use swarmpilot_runtime::geom::dist;
use swarmpilot_runtime::{Rect, Vec2};

/// Clearance kept from zone corners when routing around them (m).
pub const ROUTE_CLEARANCE_M: f32 = 1.5;

/// Shortest paths around the restricted zones on the visibility graph of the
/// zones' corners (inflated by [`ROUTE_CLEARANCE_M`]).
#[derive(Clone, Debug)]
pub struct Navigator {
    zones: Vec<Rect>,
    nodes: Vec<Vec2>,
    /// Node-to-node distance where the segment is free, else infinity.
    edges: Vec<f32>,
}

impl Navigator {
    /// The navigator of a scenario's zones.
    pub fn new(zones: &[Rect], size: f32) -> Self {
        let mut nodes = Vec::new();
        for z in zones {
            for c in z.inflate(ROUTE_CLEARANCE_M).corners() {
                let inside_area = (0.0..=size).contains(&c[0]) && (0.0..=size).contains(&c[1]);
                if inside_area && zones.iter().all(|o| !o.contains(c)) {
                    nodes.push(c);
                }
            }
        }
        let n = nodes.len();
        let mut edges = vec![f32::INFINITY; n * n];
        for a in 0..n {
            for b in 0..n {
                if a != b && segment_free(zones, nodes[a], nodes[b]) {
                    edges[a * n + b] = dist(nodes[a], nodes[b]);
                }
            }
        }
        Navigator {
            zones: zones.to_vec(),
            nodes,
            edges,
        }
    }

    /// Length of the shortest zone-free path `from → to` and its first
    /// waypoint (`to` itself when the straight line is free). Falls back to
    /// the straight line when no path exists.
    pub fn route(&self, from: Vec2, to: Vec2) -> (f32, Vec2) {
        if segment_free(&self.zones, from, to) {
            return (dist(from, to), to);
        }
        // Dijkstra over [nodes..., to], source `from`; n ≤ 4·zones, dense.
        let n = self.nodes.len();
        let goal = n;
        let mut d = vec![f32::INFINITY; n + 1];
        let mut first = vec![to; n + 1];
        let mut done = vec![false; n + 1];
        for v in 0..n {
            if segment_free(&self.zones, from, self.nodes[v]) {
                d[v] = dist(from, self.nodes[v]);
                first[v] = self.nodes[v];
            }
        }
        loop {
            let mut u = usize::MAX;
            let mut best = f32::INFINITY;
            for (v, &dv) in d.iter().enumerate() {
                if !done[v] && dv < best {
                    best = dv;
                    u = v;
                }
            }
            if u == usize::MAX || u == goal {
                break;
            }
            done[u] = true;
            for v in 0..n {
                let w = self.edges[u * n + v];
                if d[u] + w < d[v] {
                    d[v] = d[u] + w;
                    first[v] = first[u];
                }
            }
            if !done[goal] && segment_free(&self.zones, self.nodes[u], to) {
                let w = dist(self.nodes[u], to);
                if d[u] + w < d[goal] {
                    d[goal] = d[u] + w;
                    first[goal] = first[u];
                }
            }
        }
        if d[goal].is_finite() {
            (d[goal], first[goal])
        } else {
            (dist(from, to), to)
        }
    }
}

fn segment_free(zones: &[Rect], a: Vec2, b: Vec2) -> bool {
    zones.iter().all(|z| !z.hits_segment(a, b))
}
