//! Parameter initialisation, the on-policy MAPPO practice: orthogonal
//! weights (gain √2 for hidden layers, 0.01 for the policy head, 1 for the
//! value outputs), zero biases (and other vectors, such as the policy's log σ, which the
//! trainer then sets), `N(0, 1)` group embeddings.

use candle_core::{Result, Tensor};
use candle_nn::VarMap;
use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;

/// The gain of a weight matrix, by the variable's name.
pub fn gain_for(name: &str) -> f64 {
    if name.starts_with("actor.head.") {
        0.01
    } else if name.ends_with(".out.weight") || name.contains(".gate.") || name.contains(".gru_") {
        1.0
    } else {
        std::f64::consts::SQRT_2
    }
}

/// A `rows × cols` matrix with orthonormal rows or columns (whichever are
/// fewer), times `gain` (Saxe et al.; the QR of a Gaussian matrix with the
/// signs of `R`'s diagonal folded into `Q`).
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut impl Rng) -> Vec<f32> {
    let (r, c) = (rows.max(cols), rows.min(cols));
    let a = DMatrix::<f64>::from_fn(r, c, |_, _| rng.sample(StandardNormal));
    let qr = a.qr();
    let (mut q, rr) = (qr.q(), qr.r());
    for j in 0..c {
        if rr[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    // q is r × c; we need rows × cols.
    let q = if rows >= cols { q } else { q.transpose() };
    let mut out = Vec::with_capacity(rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            out.push((gain * q[(i, j)]) as f32);
        }
    }
    out
}

/// Initialises every variable of `vm`, in the sorted order of their names
/// (so the result depends only on the RNG's state).
pub fn orthogonal_init(vm: &VarMap, rng: &mut impl Rng) -> Result<()> {
    let data = vm.data().lock().expect("var map lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let shape = var.shape().clone();
        let dev = var.device().clone();
        let t = if name.ends_with(".bias") || shape.rank() == 1 {
            Tensor::zeros(&shape, var.dtype(), &dev)?
        } else if name.ends_with("embedding") {
            let v: Vec<f32> = (0..shape.elem_count())
                .map(|_| rng.sample::<f32, _>(StandardNormal))
                .collect();
            Tensor::from_vec(v, &shape, &dev)?
        } else {
            let (o, i) = shape.dims2()?;
            Tensor::from_vec(orthogonal(o, i, gain_for(name), rng), (o, i), &dev)?
        };
        var.set(&t)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn orthogonal_rows_or_columns() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for (r, c) in [(16, 5), (5, 16), (8, 8)] {
            let w = orthogonal(r, c, 1.0, &mut rng);
            let m = DMatrix::<f32>::from_row_slice(r, c, &w);
            let gram = if r >= c {
                m.transpose() * &m
            } else {
                &m * m.transpose()
            };
            let n = r.min(c);
            for i in 0..n {
                for j in 0..n {
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((gram[(i, j)] - want).abs() < 1e-5, "{r}x{c} ({i},{j})");
                }
            }
        }
    }
}
