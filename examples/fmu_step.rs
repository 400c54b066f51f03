//! Benchmark of the FMU face: the cost of one communication step through the C ABI (the FMU
//! loaded with libloading by the host code, as an FMI importer would) against the same step
//! through the Rust API, the instantiation time and the serialised state size.
//!
//! Uses the analytic neo-Hookean material point, so the figures measure the FMI layer's overhead
//! (set 9 inputs, validate F, step, get 9 outputs), not the physics.
//!
//! ```text
//! cargo build --release && cargo run --release --example fmu_step [-- fmu/Homeostat.fmu]
//! ```

use std::time::Instant;

use homeostat::fmi::model::{MaterialPoint, NeoHookean};
use homeostat::fmi::variables::model_description_xml;
use homeostat::host::{Fmu, Slave};
use nalgebra::Matrix3;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn open_fmu() -> (Option<tempfile::TempDir>, Fmu) {
    if let Some(path) = std::env::args().nth(1) {
        return (
            None,
            Fmu::open(std::path::Path::new(&path)).expect("open the FMU"),
        );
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
    std::fs::create_dir_all(dir.path().join("resources")).unwrap();
    std::fs::write(
        dir.path().join("modelDescription.xml"),
        model_description_xml(),
    )
    .unwrap();
    std::fs::copy(&so, dir.path().join("binaries/linux64/homeostat.so"))
        .expect("cargo build --release first");
    let fmu = Fmu::open_unpacked(dir.path()).unwrap();
    (Some(dir), fmu)
}

fn slave(fmu: &Fmu, vr: &dyn Fn(&str) -> u32) -> Slave {
    let mut s = fmu.instantiate("bench", false).unwrap();
    s.set_string(&[vr("model")], &["neo-hookean"]).unwrap();
    s.setup_experiment(0.0, None).unwrap();
    s.enter_initialization_mode().unwrap();
    s.exit_initialization_mode().unwrap();
    s
}

fn main() {
    let (_dir, fmu) = open_fmu();
    let vr = |n: &str| fmu.description.variable(n).unwrap().value_reference;
    let names = |p: &str| -> Vec<u32> {
        (1..=3)
            .flat_map(|i| (1..=3).map(move |j| (i, j)))
            .map(|(i, j)| vr(&format!("{p}[{i},{j}]")))
            .collect()
    };
    let (fv, pv) = (names("F"), names("P"));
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
    let mut s = slave(&fmu, &vr);
    let mut fmu_times = Vec::new();
    let mut t = 0.0;
    let mut sink = 0.0;
    for _ in 0..batches {
        let start = Instant::now();
        for k in 0..n {
            let f = f_at(k);
            let vals: Vec<f64> = (0..9).map(|m| f[(m / 3, m % 3)]).collect();
            s.set_real(&fv, &vals).unwrap();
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
        let s = slave(&fmu, &vr);
        drop(s);
        inst_times.push(start.elapsed().as_secs_f64());
    }
    let state = s.get_fmu_state(None).unwrap();
    let bytes = s.serialize_fmu_state(state).unwrap();
    let model_bytes = m.save_state().len();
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
