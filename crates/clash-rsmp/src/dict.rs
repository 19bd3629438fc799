//! The confounder dictionaries (paper Sec. Causal Learning): back-door dictionaries of
//! observable confounders (keyword embeddings, room-type prototypes) and front-door
//! dictionaries of K-means centres over training features (CLASH: 24 clusters).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Direction and landmark keywords whose embeddings form the text back-door dictionary.
pub const KEYWORDS: &[&str] = &[
    "left",
    "right",
    "straight",
    "forward",
    "ahead",
    "back",
    "around",
    "turn",
    "stop",
    "wait",
    "past",
    "through",
    "into",
    "out",
    "exit",
    "enter",
    "toward",
    "along",
    "between",
    "next to",
    "door",
    "hallway",
    "room",
    "stairs",
    "kitchen",
    "bedroom",
    "bathroom",
    "living room",
    "dining room",
    "office",
    "laundry room",
    "table",
    "bed",
    "sofa",
    "chair",
];

/// K-means++ with Lloyd iterations on rows of `data` (`[n][dim]`), seeded; returns `k`
/// centres `[k][dim]` (fewer rows than `k` give duplicates of existing rows). Hand-written:
/// 30 lines, and the clustering crates pull in linear-algebra stacks for this one call.
pub fn kmeans(data: &[f32], dim: usize, k: usize, iters: usize, seed: u64) -> Vec<f32> {
    let n = data.len().checked_div(dim).unwrap_or(0);
    if n == 0 || k == 0 {
        return vec![0.0; k * dim];
    }
    let row = |i: usize| &data[i * dim..(i + 1) * dim];
    let d2 = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres: Vec<Vec<f32>> = vec![row(rng.gen_range(0..n)).to_vec()];
    let mut best: Vec<f32> = (0..n).map(|i| d2(row(i), &centres[0])).collect();
    while centres.len() < k {
        let total: f32 = best.iter().sum();
        let pick = if total <= 0.0 {
            rng.gen_range(0..n)
        } else {
            let mut r = rng.gen::<f32>() * total;
            let mut pick = n - 1;
            for (i, b) in best.iter().enumerate() {
                r -= b;
                if r <= 0.0 {
                    pick = i;
                    break;
                }
            }
            pick
        };
        centres.push(row(pick).to_vec());
        let c = centres.len() - 1;
        for (i, b) in best.iter_mut().enumerate() {
            *b = b.min(d2(row(i), &centres[c]));
        }
    }
    let mut assign = vec![0usize; n];
    for _ in 0..iters {
        let mut changed = false;
        for (i, a) in assign.iter_mut().enumerate() {
            let (j, _) = centres
                .iter()
                .enumerate()
                .map(|(j, c)| (j, d2(row(i), c)))
                .fold((0, f32::INFINITY), |m, x| if x.1 < m.1 { x } else { m });
            if *a != j {
                *a = j;
                changed = true;
            }
        }
        let mut sums = vec![vec![0f32; dim]; k];
        let mut counts = vec![0usize; k];
        for (i, &a) in assign.iter().enumerate() {
            counts[a] += 1;
            for (s, v) in sums[a].iter_mut().zip(row(i)) {
                *s += v;
            }
        }
        for j in 0..k {
            if counts[j] > 0 {
                centres[j] = sums[j].iter().map(|s| s / counts[j] as f32).collect();
            }
        }
        if !changed {
            break;
        }
    }
    centres.concat()
}

/// Mean of the rows of each class (`labels[i] < classes`); empty classes get the overall mean.
pub fn class_means(data: &[f32], dim: usize, labels: &[usize], classes: usize) -> Vec<f32> {
    let mut sums = vec![0f32; classes * dim];
    let mut counts = vec![0usize; classes];
    let mut all = vec![0f32; dim];
    for (i, &l) in labels.iter().enumerate() {
        let r = &data[i * dim..(i + 1) * dim];
        for (a, v) in all.iter_mut().zip(r) {
            *a += v;
        }
        if l < classes {
            counts[l] += 1;
            for (s, v) in sums[l * dim..(l + 1) * dim].iter_mut().zip(r) {
                *s += v;
            }
        }
    }
    let n = labels.len().max(1) as f32;
    for c in 0..classes {
        for d in 0..dim {
            sums[c * dim + d] = if counts[c] > 0 {
                sums[c * dim + d] / counts[c] as f32
            } else {
                all[d] / n
            };
        }
    }
    sums
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kmeans_finds_separated_blobs() {
        let mut data = Vec::new();
        for c in [0.0f32, 10.0, 20.0] {
            for k in 0..20 {
                data.extend([c + (k % 5) as f32 * 0.1, -c]);
            }
        }
        let centres = kmeans(&data, 2, 3, 50, 1);
        let mut xs: Vec<f32> = centres.chunks(2).map(|c| c[0]).collect();
        xs.sort_by(f32::total_cmp);
        for (x, want) in xs.iter().zip([0.2f32, 10.2, 20.2]) {
            assert!((x - want).abs() < 1e-4, "{xs:?}");
        }
    }

    #[test]
    fn class_means_average_rows() {
        let data = [1.0, 3.0, 5.0, 10.0];
        let m = class_means(&data, 1, &[0, 0, 1, 1], 3);
        assert_eq!(m, vec![2.0, 7.5, 4.75]);
    }
}
