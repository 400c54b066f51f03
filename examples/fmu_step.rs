//! Benchmark of the FMU face: the cost of one communication step through the C ABI (the FMU
//! loaded with libloading by the host code, as an FMI importer would) against the same step
//! through the Rust API, the instantiation time and the serialised state size.
//!
//! Two parts:
//!
//! - **neo-Hookean** (default): the analytic test material point, so the figures measure the FMI
//!   layer's overhead (set 9 inputs, validate F, step, get 9 outputs), not the physics;
//! - **RVE** (`--rve`): the real material point (scene `default`, drag of water) on generated
//!   networks of the edge lengths given by `--edges` (default 40 and 100 µm at 1.5 mg/ml, seed 1),
//!   internal time step 1 s, communication steps of 1 s with F₃₃ ramped by 0.2 % per step (one
//!   uncut internal step each). Each step is taken in turn through the FMU, through
//!   [`RveMaterialPoint::do_step`] (what the FMU wraps: the step, P, σ, W; the tangent only when
//!   asked), through a material point asked for its tangent after every step (an FE² host) and
//!   through [`Simulation::advance_under`] (the bare time step), on identical states — the
//!   outputs are checked to be bitwise equal, so the three do the same work; the order of the
//!   four rotates from step to step — and the ratio of the medians is reported. Then steps at
//!   rest (F = I held, P = 0), with and without the tangent asked for. Instantiation (fmi2Instantiate … fmi2ExitInitializationMode …
//!   fmi2FreeInstance) is timed with the pre-generated network of `resources/networks/` and
//!   with a copy of the FMU without it (the network is then generated).
//!
//! ```text
//! cargo build --release && target/release/homeostat pack
//! cargo run --release --example fmu_step -- fmu/Homeostat.fmu                 # neo-Hookean
//! cargo run --release --example fmu_step -- fmu/Homeostat.fmu --rve [--edges 40,100] [--steps 8] [--repeats 3] [--scene homeostasis]
//! ```
//!
//! Without an FMU path the freshly built `libhomeostat.so` is laid out as an unpacked FMU (with
//! the presets and, for `--rve`, the networks generated into its `resources/`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use homeostat::fmi::variables::{model_description_xml, ParameterValues};
use homeostat::host::{Fmu, Slave};
use homeostat::material_point::rve::scene_for;
use homeostat::material_point::{MaterialPoint, ModelParameters, NeoHookean};
use homeostat::material_point::{ParamValue, RveMaterialPoint};
use homeostat::model::RveGeometry;
use homeostat::network::Network;
use homeostat::package::{network_file_bytes, scene_entries, ShippedNetwork};
use homeostat::simulation::Simulation;
use nalgebra::Matrix3;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

struct Args {
    fmu: Option<PathBuf>,
    rve: bool,
    edges: Vec<f64>,
    steps: Option<usize>,
    repeats: Option<usize>,
    /// Preset scene of the RVE material point (`--scene homeostasis`: cells on).
    scene: String,
}

fn parse_args() -> Args {
    let mut a = Args {
        fmu: None,
        rve: false,
        edges: vec![40.0, 100.0],
        steps: None,
        repeats: None,
        scene: "default".into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        let mut value = |name: &str| it.next().unwrap_or_else(|| panic!("{name} needs a value"));
        match x.as_str() {
            "--rve" => a.rve = true,
            "--edges" => {
                a.edges = value("--edges")
                    .split(',')
                    .map(|s| s.trim().parse().expect("--edges 40,100"))
                    .collect()
            }
            "--steps" => a.steps = Some(value("--steps").parse().expect("--steps N")),
            "--repeats" => a.repeats = Some(value("--repeats").parse().expect("--repeats N")),
            "--scene" => a.scene = value("--scene"),
            s if s.starts_with("--") => panic!("unknown option {s}"),
            s => a.fmu = Some(PathBuf::from(s)),
        }
    }
    a
}

/// The FMU: the packed archive given, or the freshly built library laid out as one.
fn open_fmu(args: &Args) -> (Option<tempfile::TempDir>, Fmu) {
    if let Some(path) = &args.fmu {
        return (None, Fmu::open(path).expect("open the FMU"));
    }
    let exe = std::env::current_exe().unwrap();
    // target/release/examples/fmu_step → target/release/deps/libhomeostat.so, built with the rlib
    let so = exe
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("deps")
        .join("libhomeostat.so");
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("binaries/linux64")).unwrap();
    std::fs::create_dir_all(dir.path().join("resources/networks")).unwrap();
    std::fs::write(
        dir.path().join("modelDescription.xml"),
        model_description_xml(),
    )
    .unwrap();
    std::fs::copy(&so, dir.path().join("binaries/linux64/homeostat.so"))
        .expect("cargo build --release first");
    for (name, bytes) in scene_entries() {
        let p = dir.path().join(&name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    if args.rve {
        for &edge in &args.edges {
            let spec = ShippedNetwork {
                edge_length: edge,
                ..ShippedNetwork::fmu_default()
            };
            let bytes = network_file_bytes(&spec.generate().unwrap()).unwrap();
            std::fs::write(
                dir.path().join("resources/networks").join(spec.file_name()),
                bytes,
            )
            .unwrap();
        }
    }
    let fmu = Fmu::open_unpacked(dir.path()).unwrap();
    (Some(dir), fmu)
}

fn vr_of(fmu: &Fmu, n: &str) -> u32 {
    fmu.description
        .variable(n)
        .unwrap_or_else(|| panic!("no variable {n}"))
        .value_reference
}

fn matrix_vrs(fmu: &Fmu, p: &str) -> Vec<u32> {
    (1..=3)
        .flat_map(|i| (1..=3).map(move |j| (i, j)))
        .map(|(i, j)| vr_of(fmu, &format!("{p}[{i},{j}]")))
        .collect()
}

fn flat(f: &Matrix3<f64>) -> Vec<f64> {
    (0..9).map(|m| f[(m / 3, m % 3)]).collect()
}

fn main() {
    let args = parse_args();
    let (_dir, fmu) = open_fmu(&args);
    if args.rve {
        for &edge in &args.edges {
            rve(&fmu, &args, edge);
        }
    } else {
        neo_hookean(&fmu);
    }
}

// --- neo-Hookean: the FMI layer's overhead -------------------------------------------------------

fn neo_hookean_slave(fmu: &Fmu) -> Slave {
    let mut s = fmu.instantiate("bench", false).unwrap();
    s.set_string(&[vr_of(fmu, "model")], &["neo-hookean"])
        .unwrap();
    s.setup_experiment(0.0, None).unwrap();
    s.enter_initialization_mode().unwrap();
    s.exit_initialization_mode().unwrap();
    s
}

fn neo_hookean(fmu: &Fmu) {
    let (fv, pv) = (matrix_vrs(fmu, "F"), matrix_vrs(fmu, "P"));
    let f_at = |k: usize| {
        Matrix3::new(
            1.0 + 1e-6 * (k % 1000) as f64,
            0.01,
            0.0,
            0.0,
            1.0,
            0.02,
            0.0,
            0.0,
            1.0,
        )
    };
    let (batches, n) = (21, 20_000);

    // through the FMU
    let mut s = neo_hookean_slave(fmu);
    let mut fmu_times = Vec::new();
    let mut t = 0.0;
    let mut sink = 0.0;
    for _ in 0..batches {
        let start = Instant::now();
        for k in 0..n {
            s.set_real(&fv, &flat(&f_at(k))).unwrap();
            s.do_step(t, 1e-3).unwrap();
            t += 1e-3;
            sink += s.get_real(&pv).unwrap()[0];
        }
        fmu_times.push(start.elapsed().as_secs_f64() / n as f64);
    }
    // through the Rust API
    let mut m = NeoHookean::new(1000.0, 2000.0).unwrap();
    let mut rust_times = Vec::new();
    for _ in 0..batches {
        let start = Instant::now();
        for k in 0..n {
            // the same work as the FMU's step: the step and the outputs it reports (P, σ, W)
            m.do_step(&f_at(k), 0.0, 1e-3).unwrap();
            sink += m.stress_pk1()[(0, 0)] + m.stress_cauchy()[(0, 0)] + m.energy_density();
        }
        rust_times.push(start.elapsed().as_secs_f64() / n as f64);
    }
    let ratios: Vec<f64> = fmu_times
        .iter()
        .zip(&rust_times)
        .map(|(a, b)| a / b)
        .collect();

    // instantiation: fmi2Instantiate .. fmi2ExitInitializationMode .. fmi2FreeInstance
    let mut inst_times = Vec::new();
    for _ in 0..200 {
        let start = Instant::now();
        let s = neo_hookean_slave(fmu);
        drop(s);
        inst_times.push(start.elapsed().as_secs_f64());
    }
    let state = s.get_fmu_state(None).unwrap();
    let bytes = s.serialize_fmu_state(state).unwrap();
    let model_bytes = m.snapshot().encode().expect("encodable").len();
    s.free_fmu_state(state).unwrap();

    println!("| quantity (neo-Hookean material point) | median |");
    println!("|---|---|");
    println!(
        "| step through the FMU: SetReal(9 F) + fmi2DoStep + GetReal(9 P) | {:.3} µs |",
        median(fmu_times.clone()) * 1e6
    );
    println!(
        "| same step through the Rust API (MaterialPoint::do_step + P, σ, W) | {:.3} µs |",
        median(rust_times.clone()) * 1e6
    );
    println!(
        "| ratio FMU / Rust (per batch, then median) | {:.1} |",
        median(ratios)
    );
    println!(
        "| instantiate + initialise + free (fmi2Instantiate … fmi2FreeInstance) | {:.1} µs |",
        median(inst_times) * 1e6
    );
    println!(
        "| serialised FMU state | {} bytes (of which model state {} bytes) |",
        bytes.len(),
        model_bytes
    );
    println!("\n({batches} batches of {n} steps; checksum {sink:.3})");
}

// --- the RVE ------------------------------------------------------------------------------------

const INTERNAL_STEP: f64 = 1.0;

fn rve_parameters(edge: f64, scene: &str, resource_dir: Option<PathBuf>) -> ModelParameters {
    let mut p = ParameterValues::start()
        .to_model_parameters(resource_dir)
        .unwrap();
    p.set("scene", ParamValue::String(scene.into()));
    p.set("edge_length", ParamValue::Real(edge));
    p.set("internal_time_step", ParamValue::Real(INTERNAL_STEP));
    p
}

fn rve_slave(fmu: &Fmu, edge: f64, scene: &str) -> Slave {
    let mut s = fmu.instantiate("bench-rve", false).unwrap();
    s.set_string(&[vr_of(fmu, "model"), vr_of(fmu, "scene")], &["rve", scene])
        .unwrap();
    s.set_real(
        &[vr_of(fmu, "edge_length"), vr_of(fmu, "internal_time_step")],
        &[edge, INTERNAL_STEP],
    )
    .unwrap();
    s.setup_experiment(0.0, None).unwrap();
    s.enter_initialization_mode().unwrap();
    s.exit_initialization_mode().unwrap();
    s
}

/// The simulation the material point builds for `p` (the same overrides of the scene), on the
/// shipped network file.
fn bare_simulation(p: &ModelParameters, network: &Path) -> Simulation {
    let (scene, _) = scene_for(p).unwrap();
    let net = Network::read_json(network).unwrap();
    Simulation::new(scene, &RveGeometry::from_network(&net)).unwrap()
}

/// Median wall time of `repeats` runs of `f`.
fn time_median(repeats: usize, mut f: impl FnMut()) -> f64 {
    median(
        (0..repeats)
            .map(|_| {
                let start = Instant::now();
                f();
                start.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn copy_dir(from: &Path, to: &Path, skip: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        if p == skip {
            continue;
        }
        let q = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &q, skip);
        } else {
            std::fs::copy(&p, &q).unwrap();
        }
    }
}

fn rve(fmu: &Fmu, args: &Args, edge: f64) {
    let big = edge > 60.0;
    let steps = args.steps.unwrap_or(if big { 8 } else { 30 });
    let repeats = args.repeats.unwrap_or(if big { 3 } else { 10 });
    let resources = fmu.root().join("resources");
    let spec = ShippedNetwork {
        edge_length: edge,
        ..ShippedNetwork::fmu_default()
    };
    let network = resources.join("networks").join(spec.file_name());
    assert!(
        network.is_file(),
        "{} is not shipped: pack with --network {edge},{},{}",
        network.display(),
        spec.concentration,
        spec.seed
    );
    let p = rve_parameters(edge, &args.scene, Some(resources.clone()));
    let (fv, pv) = (matrix_vrs(fmu, "F"), matrix_vrs(fmu, "P"));

    // one step at a time through the FMU, the material point and the bare simulation
    let mut s = rve_slave(fmu, edge, &args.scene);
    let mut m = RveMaterialPoint::from_parameters(&p).unwrap();
    // A host that asks for dP/dF after every step (an FE² host): the tangent chained as it goes.
    let mut m_tangent = RveMaterialPoint::from_parameters(&p).unwrap();
    m_tangent.tangent().unwrap();
    let mut sim = bare_simulation(&p, &network);
    let nodes = sim.solver.rve.num_nodes();
    let (mut t_fmu, mut t_mp, mut t_sim, mut t_tangent, mut newton) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let it_vr = vr_of(fmu, "newton_iterations");
    for k in 1..=steps {
        let mut f = Matrix3::identity();
        f[(2, 2)] = 1.0 + 0.002 * k as f64;
        let t = (k - 1) as f64 * INTERNAL_STEP;

        // the three in a rotating order, so that none always runs first (caches, the other
        // job's scheduling, the idle worker threads of the previous one)
        let (mut p_fmu, mut p_mp, mut p_sim, mut p_tangent) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for variant in (0..4).map(|i| (i + k) % 4) {
            let start = Instant::now();
            match variant {
                0 => {
                    s.set_real(&fv, &flat(&f)).unwrap();
                    s.do_step(t, INTERNAL_STEP).unwrap();
                    p_fmu = s.get_real(&pv).unwrap();
                    t_fmu.push(start.elapsed().as_secs_f64());
                }
                1 => {
                    m.do_step(&f, t, INTERNAL_STEP).unwrap();
                    p_mp = flat(&m.stress_pk1());
                    let _ = (m.stress_cauchy(), m.energy_density());
                    t_mp.push(start.elapsed().as_secs_f64());
                }
                2 => {
                    m_tangent.do_step(&f, t, INTERNAL_STEP).unwrap();
                    p_tangent = flat(&m_tangent.stress_pk1());
                    let _ = (m_tangent.stress_cauchy(), m_tangent.energy_density());
                    m_tangent.tangent().unwrap();
                    t_tangent.push(start.elapsed().as_secs_f64());
                }
                _ => {
                    sim.advance_under(&f, INTERNAL_STEP).unwrap();
                    p_sim = flat(&sim.stress().unwrap());
                    t_sim.push(start.elapsed().as_secs_f64());
                }
            }
        }

        assert!(
            p_fmu
                .iter()
                .zip(&p_mp)
                .all(|(a, b)| a.to_bits() == b.to_bits())
                && p_sim
                    .iter()
                    .zip(&p_mp)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
                && p_tangent
                    .iter()
                    .zip(&p_mp)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
            "step {k}: P differs between the FMU, the material point and the simulation"
        );
        newton.push(s.get_integer(&[it_vr]).unwrap()[0] as f64);
    }
    let ratio_mp: Vec<f64> = t_fmu.iter().zip(&t_mp).map(|(a, b)| a / b).collect();
    // Steps at rest: F = I held from the reference state, through the FMU, and through a
    // material point asked for its tangent after every step. Without cells (the `default`
    // scene) nothing moves and P stays 0; with them the cells pull and P grows.
    let mut rest = rve_slave(fmu, edge, &args.scene);
    let mut rest_tangent = RveMaterialPoint::from_parameters(&p).unwrap();
    rest_tangent.tangent().unwrap();
    let identity = flat(&Matrix3::identity());
    let (mut t_rest, mut t_rest_tangent) = (Vec::new(), Vec::new());
    for k in 0..steps {
        let t = k as f64 * INTERNAL_STEP;
        let start = Instant::now();
        rest.set_real(&fv, &identity).unwrap();
        rest.do_step(t, INTERNAL_STEP).unwrap();
        let p_rest = rest.get_real(&pv).unwrap();
        t_rest.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        rest_tangent
            .do_step(&Matrix3::identity(), t, INTERNAL_STEP)
            .unwrap();
        rest_tangent.tangent().unwrap();
        t_rest_tangent.push(start.elapsed().as_secs_f64());
        assert!(
            args.scene != "default" || p_rest.iter().all(|v| v.abs() < 1e-12),
            "P at rest: {p_rest:?}"
        );
    }
    drop(rest);
    let state = s.get_fmu_state(None).unwrap();
    let fmu_state_bytes = s.serialize_fmu_state(state).unwrap().len();
    // What an FE² host pays per macroscopic Newton iterate for the rollback: fmi2GetFMUstate
    // (into a reused handle) + fmi2SetFMUstate, in memory; and the serialised round trip.
    let pairs = 50;
    let get_set = time_median(pairs, || {
        let h = s.get_fmu_state(Some(state)).unwrap();
        s.set_fmu_state(h).unwrap();
    });
    let serialise = time_median(repeats, || {
        let bytes = s.serialize_fmu_state(state).unwrap();
        let h = s.deserialize_fmu_state(&bytes).unwrap();
        s.set_fmu_state(h).unwrap();
        s.free_fmu_state(h).unwrap();
    });
    s.free_fmu_state(state).unwrap();
    let model_state_bytes = m.snapshot().encode().expect("encodable").len();
    drop(s);

    // instantiation with and without the pre-generated network
    let bare = tempfile::tempdir().unwrap();
    copy_dir(fmu.root(), bare.path(), &resources.join("networks"));
    let fmu_bare = Fmu::open_unpacked(bare.path()).unwrap();
    let inst_shipped = time_median(repeats, || drop(rve_slave(fmu, edge, &args.scene)));
    let inst_generated = time_median(repeats, || drop(rve_slave(&fmu_bare, edge, &args.scene)));
    let mp_shipped = time_median(repeats, || {
        drop(RveMaterialPoint::from_parameters(&p).unwrap())
    });
    let p_bare = rve_parameters(edge, &args.scene, Some(bare.path().join("resources")));
    let mp_generated = time_median(repeats, || {
        drop(RveMaterialPoint::from_parameters(&p_bare).unwrap())
    });
    let generate = time_median(repeats, || drop(spec.generate().unwrap()));

    println!(
        "\n### RVE {edge} µm, {} mg/ml, seed {}, scene `{}`: {nodes} beam nodes; {steps} steps of 1 s (F33 +0.2 % each, {} Newton its median)\n",
        spec.concentration,
        spec.seed,
        args.scene,
        median(newton)
    );
    println!("| quantity | median |");
    println!("|---|---|");
    println!(
        "| step through the FMU: SetReal(9 F) + fmi2DoStep + GetReal(9 P) | {:.2} ms |",
        median(t_fmu.clone()) * 1e3
    );
    println!(
        "| same step, RveMaterialPoint::do_step + P, σ, W (tangent not asked) | {:.2} ms |",
        median(t_mp.clone()) * 1e3
    );
    println!(
        "| same step, Simulation::advance_under + P (no tangent) | {:.2} ms |",
        median(t_sim.clone()) * 1e3
    );
    println!(
        "| same step + fmi2GetDirectionalDerivative's tangent (asked after every step) | {:.2} ms |",
        median(t_tangent) * 1e3
    );
    println!(
        "| step at rest (F = I held; P = 0 without cells) through the FMU | {:.3} ms |",
        median(t_rest) * 1e3
    );
    println!(
        "| step at rest + tangent (asked after every step) | {:.2} ms |",
        median(t_rest_tangent) * 1e3
    );
    println!(
        "| ratio FMU / RveMaterialPoint (of medians; median of per-step ratios) | {:.3} ({:.3}) |",
        median(t_fmu.clone()) / median(t_mp.clone()),
        median(ratio_mp)
    );
    println!(
        "| ratio FMU / Simulation::advance_under (of medians) | {:.3} |",
        median(t_fmu) / median(t_sim)
    );
    println!(
        "| instantiate + initialise + free, pre-generated network (resources/networks) | {:.1} ms |",
        inst_shipped * 1e3
    );
    println!(
        "| instantiate + initialise + free, network generated | {:.1} ms |",
        inst_generated * 1e3
    );
    println!(
        "| RveMaterialPoint::from_parameters, pre-generated / generated | {:.1} ms / {:.1} ms |",
        mp_shipped * 1e3,
        mp_generated * 1e3
    );
    println!("| network::generate alone | {:.1} ms |", generate * 1e3);
    println!("| serialised FMU state (of which model state) | {fmu_state_bytes} B ({model_state_bytes} B) |");
    println!(
        "| fmi2GetFMUstate + fmi2SetFMUstate, in memory (median of {pairs}) | {:.3} ms |",
        get_set * 1e3
    );
    println!(
        "| fmi2SerializeFMUstate + fmi2DeSerializeFMUstate + fmi2SetFMUstate | {:.2} ms |",
        serialise * 1e3
    );
    println!("\n(instantiation: median of {repeats} runs)");
}
