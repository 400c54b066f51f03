//! Step 2 of the network construction (docs/MODEL.md §1): from the all-4 Voronoi network to the
//! target valency distribution, by removing a matching of fibers (each removal turns two
//! z = 4 nodes into z = 3) and adding fibers between nearby nodes (turning z = 4 nodes into
//! z = 5, 6, ...). No node loses more than one fiber, so every valency stays ≥ 3.

use nalgebra::Vector3;

use rand::seq::SliceRandom;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::io::{Fiber, Network, NetworkError};
use crate::search::PeriodicSearch;

/// Target valency distribution: `fractions[k]` is the fraction of nodes with valency
/// `min_valency + k`, renormalised to sum 1. Supported: valencies ≥ 3 (the Voronoi start has
/// 4 and a node loses at most one fiber), and — because every node of valency z > 5 joins
/// z − 4 nodes that become z = 5 — c_5 ≥ Σ_{z>5} (z−4) c_z (the default target: 5.5 % ≥ 2.2 %).
/// Other targets are a [`NetworkError::Config`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValencyTarget {
    /// Smallest valency of the distribution (3: no dangling ends).
    pub min_valency: u32,
    /// Relative frequencies, starting at `min_valency` (any positive scale).
    pub fractions: Vec<f64>,
}

impl Default for ValencyTarget {
    /// Nan 2018 as bionetgen encodes it: z = 3: 72 %, 4: 20 %, 5: 5.4 %, 6: 1.1 %,
    /// renormalised (mean ≈ 3.35).
    fn default() -> Self {
        ValencyTarget {
            min_valency: 3,
            fractions: vec![0.72, 0.20, 0.054, 0.011],
        }
    }
}

/// How the fibers added in the valency step choose their partner node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ValencyPartners {
    /// The nearest untouched valency-4 node (minimum image): the added fibers are as short as
    /// the Voronoi ones. The default, and the paper's model as written (Appendix A1).
    #[default]
    Nearest,
    /// **Reproduction of the public generator bionetgen, not the default**: a uniformly random
    /// untouched valency-4 node anywhere within the length cap L/3 (minimum image), so the added
    /// fibers are long (mean ¾·L/3 = L/4); their end nodes are then pinned in the annealing,
    /// which is what bionetgen's units-dependent length check does in a box given in µm (its
    /// check compares length·(V/N)^{1/3} with L/3, i.e. it rejects any move of a node that
    /// carries a fiber longer than N^{1/3}/3 µm ≈ 14 µm at paper scale).
    Random,
    /// As [`ValencyPartners::Random`], but the end nodes are annealed like all others (what
    /// bionetgen does when the box is given in units in which its check never fires, e.g. a
    /// unit box): the long fibers are then held only by the L/3 cap.
    RandomFree,
}

impl ValencyPartners {
    /// Whether the partners are random nodes within the cap (the bionetgen variants).
    pub fn is_random(self) -> bool {
        !matches!(self, ValencyPartners::Nearest)
    }
}

impl ValencyTarget {
    /// Normalised fractions (sum 1), as (valency, fraction).
    pub fn normalised(&self) -> Vec<(u32, f64)> {
        let s: f64 = self.fractions.iter().sum();
        self.fractions
            .iter()
            .enumerate()
            .map(|(k, f)| (self.min_valency + k as u32, f / s))
            .collect()
    }

    /// Mean valency z̄ of the target.
    pub fn mean(&self) -> f64 {
        self.normalised().iter().map(|&(z, f)| z as f64 * f).sum()
    }

    /// Checks the domain: the Voronoi start has valency 4, one removal per node reaches 3,
    /// so valencies must lie in 3..; fractions finite, non-negative, not all zero.
    pub fn check(&self) -> Result<(), NetworkError> {
        if self.min_valency < 3 {
            return Err(NetworkError::Config(format!(
                "valency target starts at {} but the generator builds valencies ≥ 3 only",
                self.min_valency
            )));
        }
        if self.fractions.is_empty()
            || self.fractions.iter().any(|f| !f.is_finite() || *f < 0.0)
            || self.fractions.iter().sum::<f64>() <= 0.0
        {
            return Err(NetworkError::Config(
                "valency fractions must be finite, non-negative and not all zero".into(),
            ));
        }
        Ok(())
    }

    /// Integer node counts per valency for `n` nodes (largest-remainder rounding), adjusted
    /// for the two parities the construction needs: the number of z = 3 nodes is even (they
    /// come in matched pairs) and the number of added fiber ends Σ (z−4)·c_z is even. Each
    /// adjustment moves one node between neighbouring valencies, i.e. 1/n of the fractions.
    pub fn counts(&self, n: usize) -> Vec<(u32, usize)> {
        let norm = self.normalised();
        let exact: Vec<f64> = norm.iter().map(|&(_, f)| f * n as f64).collect();
        let mut c: Vec<usize> = exact.iter().map(|x| x.floor() as usize).collect();
        let mut rest = n - c.iter().sum::<usize>();
        let mut order: Vec<usize> = (0..c.len()).collect();
        order.sort_by(|&i, &j| {
            (exact[j] - exact[j].floor()).total_cmp(&(exact[i] - exact[i].floor()))
        });
        for &i in order.iter().cycle() {
            if rest == 0 {
                break;
            }
            c[i] += 1;
            rest -= 1;
        }
        let idx = |z: u32| norm.iter().position(|&(zz, _)| zz == z);
        // parity of the matched (z = 3) nodes: move one node between 3 and 4
        if let Some(i3) = idx(3) {
            if c[i3] % 2 == 1 {
                match idx(4) {
                    Some(i4) if exact[i3] < c[i3] as f64 || c[i3] == 0 => {
                        c[i3] -= 1;
                        c[i4] += 1;
                    }
                    Some(i4) if c[i4] > 0 => {
                        c[i3] += 1;
                        c[i4] -= 1;
                    }
                    _ => c[i3] -= 1, // no z = 4 class: the node goes to the next class up
                }
                if c.iter().sum::<usize>() < n {
                    let i = idx(5).or(idx(4)).unwrap_or(c.len() - 1);
                    c[i] += 1;
                }
            }
        }
        // parity of added ends: move one node between 5 and 4 (or 4 and 5)
        let ends: usize = norm
            .iter()
            .zip(&c)
            .filter(|((z, _), _)| *z > 4)
            .map(|((z, _), &k)| (*z as usize - 4) * k)
            .sum();
        if ends % 2 == 1 {
            if let (Some(i5), Some(i4)) = (idx(5), idx(4)) {
                if exact[i5] < c[i5] as f64 && c[i5] > 0 {
                    c[i5] -= 1;
                    c[i4] += 1;
                } else if c[i4] > 0 {
                    c[i5] += 1;
                    c[i4] -= 1;
                } else if c[i5] > 0 {
                    c[i5] -= 1;
                    c[i4] += 1;
                }
                // (else: no z = 4 or 5 node to move; adjust_valency reports the target)
            }
        }
        norm.iter().zip(c).map(|(&(z, _), k)| (z, k)).collect()
    }
}

/// Turns an all-valency-4 network into one with exactly the valency counts of
/// [`ValencyTarget::counts`]: removes a random matching of fibers over the z = 3 nodes and
/// joins the spare ends of the z ≥ 5 nodes to their nearest partner (periodic minimum
/// image), never farther than `max_length` (µm) and never doubling a fiber.
pub fn adjust_valency(
    net: &mut Network,
    target: &ValencyTarget,
    max_length: f64,
    rng: &mut ChaCha8Rng,
) -> Result<(), NetworkError> {
    adjust_valency_with(net, target, max_length, ValencyPartners::Nearest, rng).map(|_| ())
}

/// As [`adjust_valency`], with the partner rule `partners`. Returns the number of fibers
/// added; they are the last ones of `net.fibers`.
pub fn adjust_valency_with(
    net: &mut Network,
    target: &ValencyTarget,
    max_length: f64,
    partners: ValencyPartners,
    rng: &mut ChaCha8Rng,
) -> Result<usize, NetworkError> {
    target.check()?;
    let n = net.nodes.len();
    if net.valency().iter().any(|&z| z != 4) {
        return Err(NetworkError::Generation(
            "valency adjustment starts from an all-4 (Voronoi) network".into(),
        ));
    }
    let counts = target.counts(n);
    let c3 = counts.iter().find(|c| c.0 == 3).map_or(0, |c| c.1);

    // --- removal: a random near-perfect matching, then a random subset of c3/2 of its edges
    let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n]; // (neighbour, fiber)
    for (i, f) in net.fibers.iter().enumerate() {
        if f.a != f.b {
            adj[f.a].push((f.b, i));
            adj[f.b].push((f.a, i));
        }
    }
    let matching = min_degree_matching(&adj, rng);
    if 2 * matching.len() < c3 {
        return Err(NetworkError::Generation(format!(
            "found a matching over {} nodes, {c3} z = 3 nodes are needed",
            2 * matching.len()
        )));
    }
    let mut matching = matching;
    matching.shuffle(rng);
    let mut removed = vec![false; net.fibers.len()];
    let mut lowered = vec![false; n];
    for &fi in &matching[..c3 / 2] {
        removed[fi] = true;
        lowered[net.fibers[fi].a] = true;
        lowered[net.fibers[fi].b] = true;
    }
    let mut fibers: Vec<Fiber> = net
        .fibers
        .iter()
        .zip(&removed)
        .filter(|(_, &r)| !r)
        .map(|(f, _)| *f)
        .collect();

    // --- addition. A "hub" (target z > 5) joins its z − 4 nearest untouched pool nodes,
    // which become z = 5; the z = 5 nodes still missing come as nearest pairs of untouched
    // pool nodes. Partners are always drawn from the untouched z = 4 pool (≥ 20 % of the
    // nodes for the default target), so they stay close: no straggler far apart at the end.
    let mut pool: Vec<usize> = (0..n).filter(|&i| !lowered[i]).collect();
    pool.shuffle(rng);
    let mut hubs: Vec<(u32, usize)> = counts.iter().filter(|c| c.0 > 5).copied().collect();
    hubs.sort_by_key(|h| std::cmp::Reverse(h.0)); // highest valency first
    let c5 = counts.iter().find(|c| c.0 == 5).map_or(0, |c| c.1);
    let fives_from_hubs: usize = hubs.iter().map(|&(z, k)| (z as usize - 4) * k).sum();
    if fives_from_hubs > c5 {
        return Err(NetworkError::Config(format!(
            "valency target needs {fives_from_hubs} z = 5 partners of z > 5 nodes but only {c5} z = 5 nodes"
        )));
    }
    let mut neighbours: Vec<Vec<usize>> = vec![Vec::new(); n];
    for f in &fibers {
        neighbours[f.a].push(f.b);
        neighbours[f.b].push(f.a);
    }
    let mut untouched = vec![false; n];
    for &u in &pool {
        untouched[u] = true;
    }
    // The one periodic search of the crate, over all nodes at rest; used partners are
    // filtered out by `untouched` rather than removed (bins about one pool node each).
    let box_lengths = Vector3::from(net.box_size);
    let bin = (box_lengths.product() / pool.len().max(1) as f64).cbrt();
    let positions: Vec<Vector3<f64>> = net.nodes.iter().map(|&p| Vector3::from(p)).collect();
    let search = PeriodicSearch::at_rest(box_lengths, bin, &positions);
    let mut cursor = 0usize;
    let mut next_untouched = |untouched: &[bool]| -> Option<usize> {
        while cursor < pool.len() {
            let u = pool[cursor];
            cursor += 1;
            if untouched[u] {
                return Some(u);
            }
        }
        None
    };
    let mut jobs: Vec<u32> = Vec::new(); // extra fibers of each new hub/pair starter
    for &(z, k) in &hubs {
        jobs.extend(std::iter::repeat_n(z - 4, k));
    }
    jobs.extend(std::iter::repeat_n(1, (c5 - fives_from_hubs) / 2));
    let kept = fibers.len();
    // In a small box a starter may have fewer untouched partners within `max_length` than it
    // needs (the pool thins out as partners are used): it is then passed over (it stays
    // untouched, a partner for others) and the next starter is tried. The partners of a starter
    // are chosen before any is joined, so a network that generates without passing over is the
    // same as without this rule.
    let mut passed_over = 0usize;
    for extra in jobs {
        let (u, chosen) = loop {
            let Some(u) = next_untouched(&untouched) else {
                return Err(NetworkError::Generation(format!(
                    "the valency step ran out of z = 4 nodes with {} free partners within {max_length} µm \
                     (a third of the smallest box edge; {passed_over} nodes passed over): the box is too small \
                     for this concentration (raise the edge length, or the concentration)",
                    extra
                )));
            };
            let mut chosen: Vec<(usize, [i32; 3])> = Vec::with_capacity(extra as usize);
            for _ in 0..extra {
                let free = |v: usize| {
                    untouched[v]
                        && v != u
                        && !neighbours[u].contains(&v)
                        && !chosen.iter().any(|c| c.0 == v)
                };
                let found = if partners.is_random() {
                    random_partner(net, &pool, u, max_length, rng, free)
                } else {
                    search
                        .nearest(&positions[u], max_length, free)
                        .map(|nb| (nb.index, nb.shift))
                };
                match found {
                    Some(p) => chosen.push(p),
                    None => break,
                }
            }
            if chosen.len() == extra as usize {
                break (u, chosen);
            }
            passed_over += 1;
        };
        untouched[u] = false;
        for (v, shift) in chosen {
            fibers.push(Fiber { a: u, b: v, shift });
            neighbours[u].push(v);
            neighbours[v].push(u);
            untouched[v] = false;
        }
    }
    let added = fibers.len() - kept;
    net.fibers = fibers;
    Ok(added)
}

/// A uniformly random node of `pool` that `accept`s and whose minimum image lies within
/// `max_dist` (µm) of node `u`, with the shift of that image — bionetgen's partner rule
/// (rejection sampling, as there). `None` if no such node exists (checked exhaustively after
/// many failed draws, so a rare partner is still found).
fn random_partner(
    net: &Network,
    pool: &[usize],
    u: usize,
    max_dist: f64,
    rng: &mut ChaCha8Rng,
    accept: impl Fn(usize) -> bool,
) -> Option<(usize, [i32; 3])> {
    let p = net.nodes[u];
    let image = |v: usize| -> Option<[i32; 3]> {
        let q = net.nodes[v];
        let mut d2 = 0.0;
        let mut sh = [0i32; 3];
        for k in 0..3 {
            let d = q[k] - p[k];
            let s = -(d / net.box_size[k]).round();
            sh[k] = s as i32;
            let dd = d + s * net.box_size[k];
            d2 += dd * dd;
        }
        (d2.sqrt() <= max_dist && v != u && accept(v)).then_some(sh)
    };
    for _ in 0..64 * pool.len().max(1) {
        let v = pool[rng.random_range(0..pool.len())];
        if let Some(sh) = image(v) {
            return Some((v, sh));
        }
    }
    let all: Vec<usize> = pool
        .iter()
        .copied()
        .filter(|&v| image(v).is_some())
        .collect();
    let v = *all.get(rng.random_range(0..all.len().max(1)))?;
    image(v).map(|sh| (v, sh))
}

/// A near-maximum matching by the minimum-degree heuristic (Karp–Sipser style): repeatedly
/// match a node with the fewest unmatched neighbours to its neighbour with the fewest.
/// Ties are broken by a random node priority, so the matching is random but reproducible.
/// Returns the matched fibers.
fn min_degree_matching(adj: &[Vec<(usize, usize)>], rng: &mut ChaCha8Rng) -> Vec<usize> {
    let n = adj.len();
    let prio: Vec<u64> = (0..n).map(|_| rng.random::<u64>()).collect();
    let mut matched = vec![false; n];
    let mut deg: Vec<usize> = adj.iter().map(|a| a.len()).collect();
    let maxdeg = deg.iter().copied().max().unwrap_or(0);
    // buckets of (priority, node) as binary heaps, lazily cleaned
    let mut buckets: Vec<std::collections::BinaryHeap<(u64, usize)>> = (0..=maxdeg)
        .map(|_| std::collections::BinaryHeap::new())
        .collect();
    for u in 0..n {
        buckets[deg[u]].push((prio[u], u));
    }
    let mut out = Vec::new();
    loop {
        let mut pick = None;
        for d in 1..=maxdeg {
            while let Some(&(_, u)) = buckets[d].peek() {
                if matched[u] || deg[u] != d {
                    buckets[d].pop();
                } else {
                    pick = Some(u);
                    break;
                }
            }
            if pick.is_some() {
                break;
            }
        }
        let Some(u) = pick else { break };
        let (v, fi) = adj[u]
            .iter()
            .filter(|(v, _)| !matched[*v])
            .min_by_key(|(v, _)| (deg[*v], std::cmp::Reverse(prio[*v])))
            .copied()
            .expect("deg[u] > 0 means an unmatched neighbour exists");
        matched[u] = true;
        matched[v] = true;
        out.push(fi);
        for &w in &[u, v] {
            for &(x, _) in &adj[w] {
                if !matched[x] {
                    deg[x] -= 1;
                    buckets[deg[x]].push((prio[x], x));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_hit_the_fractions_with_both_parities() {
        let t = ValencyTarget::default();
        for n in [1001usize, 5000, 5001, 74123] {
            let c = t.counts(n);
            assert_eq!(c.iter().map(|x| x.1).sum::<usize>(), n);
            let c3 = c.iter().find(|x| x.0 == 3).unwrap().1;
            assert_eq!(c3 % 2, 0);
            let ends: usize = c
                .iter()
                .filter(|x| x.0 > 4)
                .map(|x| (x.0 as usize - 4) * x.1)
                .sum();
            assert_eq!(ends % 2, 0);
            for ((z, k), (_, f)) in c.iter().zip(t.normalised()) {
                assert!((*k as f64 / n as f64 - f).abs() <= 2.0 / n as f64, "z={z}");
            }
        }
    }
}
