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

/// Direction words of GOAT's text back-door dictionary (`action_list` in VLN-GOAT's
/// [`map_nav_src/do_utils/do_intervention.py`](https://github.com/CrystalSixone/VLN-GOAT/blob/d278b41d3c9a5476b01d2cb27ec1db62dd5f8cfc/map_nav_src/do_utils/do_intervention.py), commit d278b41).
pub const DIRECTIONS: &[&str] = &[
    "right", "left", "down", "up", "forward", "around", "straight", "into", "front", "behind",
    "exit", "enter", "besides", "through", "stop", "out", "wait", "passed", "climb", "leave",
    "past", "before", "after", "between", "in", "along", "cross", "end", "head", "inside",
    "outside", "across", "towards", "face", "ahead", "toward",
];

/// Where the words occur in a tokenised text: `(word, first token, tokens)` for every
/// occurrence of a word's word pieces (`words[w]`, without `##` on the first) that starts
/// and ends on word boundaries (neither its first token nor the token after it is a `##`
/// continuation). Longer words are matched first, and occurrences do not overlap.
pub fn word_spans(tokens: &[String], words: &[Vec<String>]) -> Vec<(usize, usize, usize)> {
    let mut by_len: Vec<usize> = (0..words.len()).filter(|&w| !words[w].is_empty()).collect();
    by_len.sort_by_key(|&w| std::cmp::Reverse(words[w].len()));
    let cont = |i: usize| tokens.get(i).is_some_and(|t| t.starts_with("##"));
    let mut taken = vec![false; tokens.len()];
    let mut out = Vec::new();
    for w in by_len {
        let n = words[w].len();
        for start in 0..tokens.len().saturating_sub(n - 1) {
            let span = start..start + n;
            if tokens[span.clone()] == words[w][..]
                && !cont(start)
                && !cont(start + n)
                && !taken[span.clone()].iter().any(|&t| t)
            {
                taken[span].iter_mut().for_each(|t| *t = true);
                out.push((w, start, n));
            }
        }
    }
    out.sort_by_key(|&(_, start, _)| start);
    out
}

/// Mean contextual states of words and how often they occur (GOAT's back-door dictionaries:
/// each word's encoder states averaged over every occurrence in the training instructions,
/// with its share of all occurrences as the prior P(z)).
#[derive(Debug, Clone, PartialEq)]
pub struct WordMeans {
    /// The words that occurred, in the order asked.
    pub words: Vec<String>,
    /// `[k][dim]`: the mean state of each (a word of several tokens: their mean).
    pub rows: Vec<f32>,
    /// Occurrences of each.
    pub counts: Vec<usize>,
}

impl WordMeans {
    /// Each word's share of the occurrences (sums to 1).
    pub fn prior(&self) -> Vec<f32> {
        let total = self.counts.iter().sum::<usize>().max(1) as f32;
        self.counts.iter().map(|&c| c as f32 / total).collect()
    }
}

/// Accumulates [`WordMeans`] over texts.
#[derive(Debug, Clone)]
pub struct WordMeanSums {
    words: Vec<String>,
    pieces: Vec<Vec<String>>,
    dim: usize,
    sums: Vec<f32>,
    counts: Vec<usize>,
}

impl WordMeanSums {
    /// `pieces[w]`: word `w` as the tokenizer splits it.
    pub fn new(words: &[&str], pieces: Vec<Vec<String>>, dim: usize) -> Self {
        Self {
            words: words.iter().map(|w| w.to_string()).collect(),
            sums: vec![0.0; words.len() * dim],
            counts: vec![0; words.len()],
            pieces,
            dim,
        }
    }

    /// One text's tokens and its states (`[tokens][dim]`).
    pub fn add(&mut self, tokens: &[String], states: &[f32]) {
        let d = self.dim;
        for (w, start, n) in word_spans(tokens, &self.pieces) {
            let sum = &mut self.sums[w * d..(w + 1) * d];
            for t in start..start + n {
                for (a, v) in sum.iter_mut().zip(&states[t * d..(t + 1) * d]) {
                    *a += v / n as f32;
                }
            }
            self.counts[w] += 1;
        }
    }

    /// The words that occurred at least once.
    pub fn finish(self) -> WordMeans {
        let d = self.dim;
        let mut out = WordMeans {
            words: Vec::new(),
            rows: Vec::new(),
            counts: Vec::new(),
        };
        for (w, &c) in self.counts.iter().enumerate().filter(|(_, &c)| c > 0) {
            out.words.push(self.words[w].clone());
            out.rows
                .extend(self.sums[w * d..(w + 1) * d].iter().map(|s| s / c as f32));
            out.counts.push(c);
        }
        out
    }
}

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

/// Index of the nearest of `centres` (`[k][dim]`) for every row of `data` (`[n][dim]`).
pub fn nearest(data: &[f32], centres: &[f32], dim: usize) -> Vec<usize> {
    let d2 = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
    data.chunks_exact(dim)
        .map(|r| {
            centres
                .chunks_exact(dim)
                .enumerate()
                .map(|(j, c)| (j, d2(r, c)))
                .fold((0, f32::INFINITY), |m, x| if x.1 < m.1 { x } else { m })
                .0
        })
        .collect()
}

/// CLASH's front-door dictionary as its trainer makes it (`KMeansPicker` in the released
/// [`vlnce_baselines/causal/data_utils.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/causal/data_utils.py)): trajectory-level rows clustered by K-means into
/// `k` clusters, and the dictionary one randomly drawn member of each cluster, drawn again
/// on a schedule ([`FrontDoorPool::draw`]). A cluster left without members (fewer distinct
/// rows than clusters) keeps its centre.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontDoorPool {
    /// `[n][dim]` row-major.
    pub rows: Vec<f32>,
    pub dim: usize,
    /// `[k][dim]`: the K-means centres.
    pub centres: Vec<f32>,
    /// Cluster of every row.
    pub labels: Vec<usize>,
}

impl FrontDoorPool {
    /// Cluster `rows` (`[n][dim]`) into `k` (30 Lloyd iterations, seeded).
    pub fn new(rows: Vec<f32>, dim: usize, k: usize, seed: u64) -> Self {
        let centres = kmeans(&rows, dim, k, 30, seed);
        let labels = nearest(&rows, &centres, dim);
        Self {
            rows,
            dim,
            centres,
            labels,
        }
    }

    pub fn clusters(&self) -> usize {
        self.centres.len().checked_div(self.dim).unwrap_or(0)
    }

    /// One member of every cluster, drawn with `rng` (`[k][dim]`).
    pub fn draw(&self, rng: &mut impl Rng) -> Vec<f32> {
        let k = self.clusters();
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); k];
        for (i, &l) in self.labels.iter().enumerate() {
            members[l].push(i);
        }
        let dim = self.dim;
        members
            .iter()
            .enumerate()
            .flat_map(|(j, m)| {
                let row = if m.is_empty() {
                    &self.centres[j * dim..(j + 1) * dim]
                } else {
                    let i = m[rng.gen_range(0..m.len())];
                    &self.rows[i * dim..(i + 1) * dim]
                };
                row.to_vec()
            })
            .collect()
    }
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
    fn a_front_door_draw_takes_one_member_of_every_cluster() {
        let mut rows = Vec::new();
        for c in [0.0f32, 100.0, 200.0] {
            for k in 0..10 {
                rows.extend([c + k as f32, 1.0]);
            }
        }
        let pool = FrontDoorPool::new(rows.clone(), 2, 3, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let draws: Vec<Vec<f32>> = (0..20).map(|_| pool.draw(&mut rng)).collect();
        for d in &draws {
            let mut xs: Vec<f32> = d.chunks(2).map(|r| r[0]).collect();
            xs.sort_by(f32::total_cmp);
            // One row of each blob, and a row of the pool (not a centre).
            for (x, lo) in xs.iter().zip([0.0f32, 100.0, 200.0]) {
                assert!((lo..lo + 10.0).contains(x) && x.fract() == 0.0, "{xs:?}");
            }
        }
        assert!(
            draws.iter().any(|d| d != &draws[0]),
            "20 draws were all the same"
        );
    }

    fn pieces(s: &str) -> Vec<String> {
        s.split(' ').map(String::from).collect()
    }

    #[test]
    fn words_match_whole_words_longest_first() {
        let tokens =
            pieces("[CLS] turn left into the living room , not the left ##over room [SEP]");
        let words = [pieces("left"), pieces("room"), pieces("living room")];
        let spans = word_spans(&tokens, &words);
        // "left" twice? No: "left ##over" is another word; "room" once alone, once inside
        // "living room", which wins.
        assert_eq!(spans, vec![(0, 2, 1), (2, 5, 2), (1, 12, 1)]);
    }

    #[test]
    fn word_means_average_each_occurrence_and_give_priors() {
        let words = ["left", "living room", "stairs"];
        let mut sums = WordMeanSums::new(&words, words.iter().map(|w| pieces(w)).collect(), 1);
        sums.add(&pieces("left living room left"), &[1.0, 2.0, 4.0, 3.0]);
        sums.add(&pieces("left"), &[5.0]);
        let m = sums.finish();
        assert_eq!(m.words, vec!["left", "living room"]);
        // left: (1 + 3 + 5) / 3; living room: the mean of its two tokens.
        assert_eq!(m.rows, vec![3.0, 3.0]);
        assert_eq!(m.counts, vec![3, 1]);
        assert_eq!(m.prior(), vec![0.75, 0.25]);
    }

    #[test]
    fn class_means_average_rows() {
        let data = [1.0, 3.0, 5.0, 10.0];
        let m = class_means(&data, 1, &[0, 0, 1, 1], 3);
        assert_eq!(m, vec![2.0, 7.5, 4.75]);
    }
}
