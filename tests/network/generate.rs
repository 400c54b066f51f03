//! Acceptance criteria of the generator (issue #4), measured on the output network with
//! checks written here independently of the library's descriptor code: lengths and cosines
//! from node positions and image shifts, the targets' CDFs from their formulas (Eq. A2 and
//! the integral of Eq. A3), Eq. 1 by hand, union–find connectivity.

use homeostat::network::{self, voronoi, GeneratorConfig, Network, ValencyPartners, ValencyTarget};
use rand::SeedableRng;

const D_UM: f64 = 0.18;
const VC_ML_PER_G: f64 = 0.73;

fn lognormal_cdf(l: f64) -> f64 {
    0.5 + 0.5 * libm::erf((l.ln() + 0.3) / (std::f64::consts::SQRT_2 * 0.6008))
}

fn cosine_cdf(b: f64) -> f64 {
    // ∫_{-1}^{β} Σ b_k (1−x)^{2k−1} dx, up to the constant C(−1) ≈ 7e-5 of the truncated series
    let t = 1.0 - b;
    1.0 - (0.6467 / 2.0 * t.powi(2) - 0.1267 / 4.0 * t.powi(4) + 0.0200 / 6.0 * t.powi(6))
}

fn ks(mut x: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
    x.sort_by(f64::total_cmp);
    let n = x.len() as f64;
    x.iter()
        .enumerate()
        .map(|(i, &v)| {
            let c = cdf(v);
            ((i + 1) as f64 / n - c).max(c - i as f64 / n)
        })
        .fold(0.0, f64::max)
}

/// n·ω², the unbinned Cramér–von Mises statistic Σ_k (C(x_(k)) − (k−½)/n)².
fn cvm(mut x: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
    x.sort_by(f64::total_cmp);
    let n = x.len() as f64;
    x.iter()
        .enumerate()
        .map(|(k, &v)| (cdf(v) - (k as f64 + 0.5) / n).powi(2))
        .sum()
}

fn vectors(net: &Network) -> Vec<[f64; 3]> {
    net.fibers
        .iter()
        .map(|f| {
            let (a, b) = (net.nodes[f.a], net.nodes[f.b]);
            std::array::from_fn(|k| b[k] + net.box_size[k] * f.shift[k] as f64 - a[k])
        })
        .collect()
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn lengths_normalised(net: &Network) -> Vec<f64> {
    let v: f64 = net.box_size.iter().product();
    let s = (net.nodes.len() as f64 / v).cbrt();
    vectors(net).into_iter().map(|x| norm(x) * s).collect()
}

fn cosines(net: &Network) -> Vec<f64> {
    let mut dirs: Vec<Vec<[f64; 3]>> = vec![Vec::new(); net.nodes.len()];
    for (f, v) in net.fibers.iter().zip(vectors(net)) {
        let l = norm(v);
        let u = [v[0] / l, v[1] / l, v[2] / l];
        dirs[f.a].push(u);
        dirs[f.b].push([-u[0], -u[1], -u[2]]);
    }
    let mut out = Vec::new();
    for d in &dirs {
        for i in 0..d.len() {
            for j in i + 1..d.len() {
                out.push(d[i][0] * d[j][0] + d[i][1] * d[j][1] + d[i][2] * d[j][2]);
            }
        }
    }
    out
}

fn components(net: &Network) -> usize {
    let mut parent: Vec<usize> = (0..net.nodes.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for f in &net.fibers {
        let (a, b) = (find(&mut parent, f.a), find(&mut parent, f.b));
        parent[a] = b;
    }
    (0..net.nodes.len())
        .filter(|&i| find(&mut parent, i) == i)
        .count()
}

#[test]
fn five_thousand_node_network_meets_every_criterion() {
    // 1.5 mg/ml in a 100 µm cube: ≈ 5 000 nodes (docs/MODEL.md §1 scaling: N ∝ V)
    let cfg = GeneratorConfig::cube(1.5, 100.0, 2024);
    let (net, rep) = network::generate(&cfg, None).unwrap();
    let n = net.nodes.len();
    assert!(n >= 4700, "{n} nodes");
    assert_eq!(rep.nodes, n);

    // distributions, unbinned, against the formulas
    let l = lengths_normalised(&net);
    let c = cosines(&net);
    let ks_l = ks(l.clone(), lognormal_cdf);
    let ks_c = ks(c.clone(), cosine_cdf);
    assert!(ks_l <= 0.02, "KS length {ks_l}");
    assert!(ks_c <= 0.02, "KS cosine {ks_c}");
    assert!((ks_l - rep.final_.ks_length).abs() < 1e-9);

    // valency fractions within 0.5 percentage points; no dangling ends
    let mut z = vec![0usize; net.nodes.len()];
    for f in &net.fibers {
        z[f.a] += 1;
        z[f.b] += 1;
    }
    assert!(z.iter().all(|&k| k >= 3));
    let target = [0.72, 0.20, 0.054, 0.011];
    let sum: f64 = target.iter().sum();
    for (k, t) in target.iter().enumerate() {
        let frac = z.iter().filter(|&&v| v == k + 3).count() as f64 / n as f64;
        assert!(
            (frac - t / sum).abs() <= 0.005,
            "z = {}: {frac} vs {}",
            k + 3,
            t / sum
        );
    }
    assert_eq!(z.iter().filter(|&&v| v > 6).count(), 0);

    // concentration, Eq. 1 by hand, within 1 %
    let ltot: f64 = vectors(&net).into_iter().map(norm).sum();
    let rho = std::f64::consts::PI * D_UM * D_UM * ltot / (4.0 * 1e6) / VC_ML_PER_G * 1e3;
    assert!((rho / 1.5 - 1.0).abs() <= 0.01, "ρ = {rho}");

    // length cap L/3
    assert!(vectors(&net).into_iter().all(|v| norm(v) <= 100.0 / 3.0));

    // one connected component, spanning the periodic box in three directions
    assert_eq!(components(&net), 1);
    assert_eq!(rep.connectivity.components, 1);
    assert_eq!(rep.connectivity.periodic_rank, 3);

    // the energy falls by ≥ 100× from the Voronoi start: binned (the annealed quantity) and
    // unbinned CvM on the regenerated Voronoi start
    let e0 = rep.voronoi.energy_length + rep.voronoi.energy_cosine;
    let e1 = rep.final_.energy_length + rep.final_.energy_cosine;
    assert!(e0 / e1 >= 100.0, "binned energy ratio {}", e0 / e1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(1);
    let vor = voronoi::periodic_voronoi(cfg.box_size, rep.voronoi_seeds, &mut rng).unwrap();
    assert_eq!(vor.nodes.len(), n, "same start as the generator");
    let u0 = cvm(lengths_normalised(&vor), lognormal_cdf) + cvm(cosines(&vor), cosine_cdf);
    let u1 = cvm(l, lognormal_cdf) + cvm(c, cosine_cdf);
    assert!(u0 / u1 >= 100.0, "unbinned energy ratio {}", u0 / u1);

    // T0 was calibrated to the paper's criterion: uphill moves accepted with p ≈ 0.5 at first
    assert!((rep.anneal.t0_uphill_acceptance - 0.5).abs() < 1e-6);
    let a = rep.anneal.first_stage_uphill_acceptance;
    assert!(
        (0.3..=0.7).contains(&a),
        "first-stage uphill acceptance {a}"
    );

    // the file round-trips
    let back = Network::from_json_str(&net.to_json_string()).unwrap();
    assert_eq!(back, net);
}

#[test]
fn same_seed_same_bytes_whatever_the_thread_count() {
    // ≈ 1 100 nodes
    let cfg = GeneratorConfig::cube(1.5, 60.0, 77);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| network::generate(&cfg, None).unwrap().0.to_json_string())
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(one, two);
    let other = network::generate(
        &GeneratorConfig {
            seed: 78,
            ..cfg.clone()
        },
        None,
    )
    .unwrap()
    .0;
    assert_ne!(other.to_json_string(), one);
}

#[test]
fn bad_configurations_are_errors_not_panics() {
    for cfg in [
        GeneratorConfig::cube(-1.0, 100.0, 1),
        GeneratorConfig::cube(f64::NAN, 100.0, 1),
        GeneratorConfig::cube(1.5, 0.0, 1),
        GeneratorConfig::cube(1.5, 5.0, 1), // fewer than 8 seeds
        GeneratorConfig {
            valency: network::ValencyTarget {
                min_valency: 2,
                fractions: vec![0.5, 0.5],
            },
            ..GeneratorConfig::cube(1.5, 60.0, 1)
        },
        GeneratorConfig {
            valency: network::ValencyTarget {
                min_valency: 3,
                fractions: vec![0.70, 0.20, 0.06, 0.025, 0.015],
            },
            ..GeneratorConfig::cube(1.5, 60.0, 1)
        },
    ] {
        assert!(matches!(
            network::generate(&cfg, None),
            Err(network::NetworkError::Config(_))
        ));
    }
}

#[test]
fn cuboid_box_and_a_wider_valency_target() {
    // z = 3..7; hubs of valency 6 and 7 take their partners from the z = 4 pool (which needs
    // c5 ≥ 2 c6 + 3 c7; a target violating that is a Config error, tested below)
    let cfg = GeneratorConfig {
        box_size: [80.0, 50.0, 65.0],
        valency: network::ValencyTarget {
            min_valency: 3,
            fractions: vec![0.70, 0.19, 0.08, 0.02, 0.01],
        },
        ..GeneratorConfig::cube(1.5, 80.0, 9)
    };
    let (net, rep) = network::generate(&cfg, None).unwrap();
    let n = net.nodes.len() as f64;
    let z = net.valency();
    for (k, f) in [0.70, 0.19, 0.08, 0.02, 0.01].iter().enumerate() {
        let frac = z.iter().filter(|&&v| v as usize == k + 3).count() as f64 / n;
        assert!((frac - f).abs() <= 0.005, "z = {}: {frac}", k + 3);
    }
    // the cap is a third of the smallest edge, in µm
    assert_eq!(rep.anneal_config.max_fiber_length, 50.0 / 3.0);
    assert!(vectors(&net).into_iter().all(|v| norm(v) <= 50.0 / 3.0));
    assert!(net
        .nodes
        .iter()
        .all(|p| (0..3).all(|k| p[k] >= 0.0 && p[k] < cfg.box_size[k])));
    assert!((net.concentration_mg_per_ml() / 1.5 - 1.0).abs() < 0.01);
    assert_eq!(components(&net), 1);
    assert!(ks(lengths_normalised(&net), lognormal_cdf) <= 0.02);
    assert!(ks(cosines(&net), cosine_cdf) <= 0.02);
}

/// The bionetgen reproduction (`ValencyPartners::Random`): the fibers added in the valency step
/// join uniformly random valency-4 nodes within the cap R = L/3 (minimum image), so their lengths
/// r follow the uniform-in-a-ball law P(r ≤ x) = (x/R)³ (mean ¾R), and their end nodes keep their
/// Voronoi positions through the annealing; everything else (valency counts, concentration,
/// connectivity) is met as by the default generator.
#[test]
fn random_valency_partners_reproduce_bionetgen_long_fibers() {
    let edge = 100.0;
    let r_cap = edge / 3.0;
    let cfg = GeneratorConfig {
        valency_partners: ValencyPartners::Random,
        ..GeneratorConfig::cube(1.5, edge, 5)
    };
    let (net, rep) = network::generate(&cfg, None).unwrap();
    let n = net.nodes.len();

    // the number of added fibers from the valency counts: Σ_{z>4} (z − 4)·c_z / 2
    let z = net.valency();
    let ends: usize = z.iter().filter(|&&v| v > 4).map(|&v| v as usize - 4).sum();
    assert_eq!(rep.added_fibers.count, ends / 2);
    let k = ends / 2;
    assert!(k > 100, "{k} added fibers");
    let v = vectors(&net);
    let added: Vec<f64> = v[v.len() - k..].iter().map(|&x| norm(x)).collect();
    let others: Vec<f64> = v[..v.len() - k].iter().map(|&x| norm(x)).collect();

    // lengths: uniform in the ball of radius R (KS at the 0.1 % level: 1.95/√k), mean ¾R
    // within 4 standard errors (sd of r is R·√(3/80))
    assert!(added.iter().all(|&r| r <= r_cap * (1.0 + 1e-12)));
    let d = ks(added.iter().map(|r| r / r_cap).collect(), |x| {
        x.clamp(0.0, 1.0).powi(3)
    });
    assert!(d < 1.95 / (k as f64).sqrt(), "KS against (r/R)³: {d}");
    let mean = added.iter().sum::<f64>() / k as f64;
    assert!(
        (mean / r_cap - 0.75).abs() < 4.0 * (3.0f64 / 80.0).sqrt() / (k as f64).sqrt(),
        "mean {mean} µm"
    );
    let mean_others = others.iter().sum::<f64>() / others.len() as f64;
    assert!(
        mean > 3.0 * mean_others,
        "added {mean} µm, others {mean_others} µm"
    );
    assert!((rep.added_fibers.mean_length - mean).abs() < 1e-9 * mean);
    let share =
        added.iter().sum::<f64>() / (added.iter().sum::<f64>() + others.iter().sum::<f64>());
    assert!((rep.added_fibers.fraction_of_length - share).abs() < 1e-12);

    // pinned: the end nodes of the added fibers sit exactly where the Voronoi put them, while
    // the other nodes were annealed
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(1);
    let vor = voronoi::periodic_voronoi(cfg.box_size, rep.voronoi_seeds, &mut rng).unwrap();
    let mut pinned = vec![false; n];
    for f in &net.fibers[net.fibers.len() - k..] {
        pinned[f.a] = true;
        pinned[f.b] = true;
    }
    assert_eq!(rep.pinned_nodes, pinned.iter().filter(|&&p| p).count());
    assert!((0..n)
        .filter(|&i| pinned[i])
        .all(|i| net.nodes[i] == vor.nodes[i]));
    let moved = (0..n)
        .filter(|&i| !pinned[i] && net.nodes[i] != vor.nodes[i])
        .count();
    assert!(
        moved as f64 > 0.95 * (n - rep.pinned_nodes) as f64,
        "{moved} free nodes moved"
    );

    // the rest as by the default generator: concentration (Eq. 1 by hand, long fibers
    // included), valency counts, no dangling ends, one spanning component
    let ltot: f64 = v.iter().map(|&x| norm(x)).sum();
    let rho = std::f64::consts::PI * D_UM * D_UM * ltot / (4.0 * edge.powi(3)) / VC_ML_PER_G * 1e3;
    assert!((rho / 1.5 - 1.0).abs() <= 0.01, "ρ = {rho}");
    let default = network::generate(&GeneratorConfig::cube(1.5, edge, 5), None)
        .unwrap()
        .1;
    assert!(
        n < default.nodes,
        "the long fibers take length from the others: {n} vs {} nodes",
        default.nodes
    );
    for (zz, t) in ValencyTarget::default().normalised() {
        let frac = z.iter().filter(|&&x| x == zz).count() as f64 / n as f64;
        assert!(
            (frac - t).abs() <= 2.0 / n as f64,
            "z = {zz}: {frac} vs {t}"
        );
    }
    assert!(z.iter().all(|&x| x >= 3));
    assert_eq!(components(&net), 1);
    assert_eq!(rep.connectivity.periodic_rank, 3);

    // the default generator's added fibers are short (nearest partners)
    assert!(default.added_fibers.mean_length < 2.0 * default.added_fibers.mean_length_others);

    // the file records the variant, and reads back
    let text = net.to_json_string();
    assert!(text.contains("\"valency_partners\":\"random\""));
    assert_eq!(Network::from_json_str(&text).unwrap(), net);
    assert!(
        !network::generate(&GeneratorConfig::cube(1.5, 60.0, 5), None)
            .unwrap()
            .0
            .to_json_string()
            .contains("valency_partners")
    );

    // free variant: same partners, annealed; the cap still holds them and they stay long
    let free = GeneratorConfig {
        valency_partners: ValencyPartners::RandomFree,
        ..cfg.clone()
    };
    let (fnet, frep) = network::generate(&free, None).unwrap();
    assert_eq!(frep.pinned_nodes, 0);
    assert!(
        frep.added_fibers.mean_length > 0.6 * r_cap,
        "{:?}",
        frep.added_fibers
    );
    assert!(vectors(&fnet).into_iter().all(|x| norm(x) <= r_cap));
}

/// Small RVEs generate (issue #17): a 30 µm cube at 1.5 mg/ml failed in the valency step for 3 of
/// 4 seeds ("no z = 4 partner within 10 µm"), since a starter node near a thinned-out region had
/// too few free partners; such starters are now passed over. The valencies are the target's
/// counts exactly (recounted here).
/// A box below the generator's minimum is refused with the smallest edge for the concentration.
#[test]
fn small_boxes_generate_or_name_the_smallest_edge() {
    for seed in 1..=4 {
        let cfg = GeneratorConfig::cube(1.5, 30.0, seed);
        let (net, _) = network::generate(&cfg, None).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(lengths(&net).iter().all(|l| l.is_finite() && *l > 0.0));
        let mut z = vec![0usize; net.nodes.len()];
        for f in &net.fibers {
            z[f.a] += 1;
            z[f.b] += 1;
        }
        let counts = cfg.valency.counts(net.nodes.len());
        for (valency, count) in counts {
            let found = z.iter().filter(|&&v| v == valency as usize).count();
            assert_eq!(found, count, "seed {seed}: nodes of valency {valency}");
        }
    }
    let err = network::generate(&GeneratorConfig::cube(1.5, 10.0, 1), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("at least [") && err.contains("raise the edge length"),
        "{err}"
    );
}

/// Fiber lengths (µm) from node positions and image shifts.
fn lengths(net: &Network) -> Vec<f64> {
    vectors(net).into_iter().map(norm).collect()
}
