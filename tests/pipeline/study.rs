//! `homeostat study`: on a tiny scene, two values of a knob on one seed write the CSV, the
//! Markdown table and the plot; the reference's errors are exactly zero, the other value's error
//! is the one a direct run of both scenes gives; resuming runs nothing again.

use std::path::Path;
use std::process::Command;

use homeostat::model::{self, RveGeometry};
use homeostat::network::{Fiber, Network};
use homeostat::scene::Scene;
use homeostat::simulation::Simulation;
use nalgebra::Vector3;

const SCENE: &str = r#"description = "study test"
[rve]
network_file = "net.json"
[protocol]
kind = "uniaxial_strain"
axis = 3
strain = 0.01
duration = 1.0
[solver]
time_step = 0.5
"#;

fn write_network(dir: &Path) -> Network {
    let g = model::random_geometry(40, Vector3::new(12.0, 12.0, 12.0), 4, 11);
    let net = Network {
        box_size: [g.box_lengths.x, g.box_lengths.y, g.box_lengths.z],
        nodes: g.nodes.iter().map(|x| [x.x, x.y, x.z]).collect(),
        fibers: g
            .fibers
            .iter()
            .map(|&(a, b, shift)| Fiber { a, b, shift })
            .collect(),
        generator: None,
    };
    net.write_json(dir.join("net.json")).unwrap();
    net
}

fn study(scene: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "study",
        "elements",
        "--values",
        "1,2",
        "--scene",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args(&args)
        .output()
        .unwrap()
}

/// P at the end of the scene with `elements` beam elements per fiber, run directly.
fn direct_p(net: &Network, elements: usize) -> [f64; 9] {
    let mut scene = Scene::from_toml_str(SCENE, "test").unwrap();
    scene.rve.elements_per_fiber = elements;
    let mut sim = Simulation::new(scene, &RveGeometry::from_network(net)).unwrap();
    while !sim.finished() {
        sim.step().unwrap();
    }
    let p = sim.stress().unwrap();
    std::array::from_fn(|k| p[(k / 3, k % 3)])
}

#[test]
fn a_study_writes_its_outputs_measures_errors_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let net = write_network(dir.path());
    let scene = dir.path().join("scene.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let out = dir.path().join("out");
    let r = study(&scene, &out, &[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for f in ["study.csv", "study.md", "study.png"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    assert_eq!(
        &std::fs::read(out.join("study.png")).unwrap()[..4],
        b"\x89PNG"
    );
    let csv = std::fs::read_to_string(out.join("study.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    let head: Vec<&str> = lines[0].split(',').collect();
    let col = |row: &str, name: &str| -> String {
        let k = head.iter().position(|h| *h == name).unwrap();
        row.split(',').nth(k).unwrap().to_string()
    };
    let num = |row: &str, name: &str| col(row, name).parse::<f64>().unwrap();
    let (coarse, reference) = (lines[1], lines[2]);
    assert_eq!(col(reference, "value"), "2");
    assert_eq!(col(reference, "reference"), "true");
    for q in ["p_error", "tangent_error", "e2_error"] {
        assert_eq!(num(reference, q), 0.0, "{q} of the reference");
    }
    // The coarse value's error is the one of two direct runs of the scenes.
    let (p1, p2) = (direct_p(&net, 1), direct_p(&net, 2));
    let diff: f64 = p1.iter().zip(&p2).map(|(a, b)| (a - b).powi(2)).sum();
    let expected = diff.sqrt() / p2.iter().map(|b| b * b).sum::<f64>().sqrt();
    let measured = num(coarse, "p_error");
    assert!(expected > 0.0);
    assert!(
        (measured - expected).abs() <= 1e-12 * expected,
        "{measured} vs {expected}"
    );
    assert!(num(coarse, "tangent_error") > 0.0 && num(coarse, "wall_s") > 0.0);
    let md = std::fs::read_to_string(out.join("study.md")).unwrap();
    assert!(md.contains("| 2 (reference) |"), "{md}");

    // A second study into the same directory is refused without --resume or --force.
    let r = study(&scene, &out, &[]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--resume"));
    // Resuming runs nothing: the stored runs are reused (untouched files, the same CSV with
    // the first invocation's wall times).
    let runs = out.join("runs");
    let stamps = |d: &Path| -> Vec<(String, std::time::SystemTime)> {
        let mut v: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (
                    e.file_name().to_string_lossy().into_owned(),
                    e.metadata().unwrap().modified().unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    let before = stamps(&runs);
    let r = study(&scene, &out, &["--resume"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("2 of 2 runs were finished already"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    assert_eq!(stamps(&runs), before);
    assert_eq!(std::fs::read_to_string(out.join("study.csv")).unwrap(), csv);
}

#[test]
fn a_bad_value_names_the_key_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    write_network(dir.path());
    let scene = dir.path().join("scene.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let out = dir.path().join("out");
    let r = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args(["study", "dt", "--values", "0.5,-1", "--scene"])
        .arg(&scene)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(
        e.contains("solver.time_step = -1") && e.contains("time_step"),
        "{e}"
    );
    let r = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args([
            "study",
            "effects.cells.search_skin",
            "--values",
            "1",
            "--scene",
        ])
        .arg(&scene)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(e.contains("[effects.cells]"), "{e}");
    assert!(
        !out.join("runs").exists() || std::fs::read_dir(out.join("runs")).unwrap().count() == 0
    );
}

/// The residual fraction a study reads off a run whose cells are disrupted: without crosslinkers
/// nothing holds the deformation once the adhesions have dissolved, so p(end)/p_h is 0 to the
/// solver's tolerance (E5's first case), while p_h is the tension the cell had built.
#[test]
fn a_disrupted_run_without_crosslinkers_leaves_no_residual_fraction() {
    let scene = Scene::from_toml_str(
        r#"
[rve]
edge_length = 30.0
seed = 1
[effects.drag]
viscosity = 6.9e-4
[effects.cells]
count = 1
max_focal_adhesions = 12
clusters_per_adhesion = 6
binding_rate = 0.3
stress_fiber_stiffness = 50.0
contraction_speed = 0.2
disrupt_time = 10.0
[protocol]
kind = "hold"
duration = 25.0
[solver]
time_step = 1.0
"#,
        "disrupted.toml",
    )
    .unwrap();
    let held = homeostat::study::measure(scene.clone(), Path::new(".")).unwrap();
    let r = held
        .residual_fraction
        .expect("a run disrupted before its end has a residual fraction");
    assert!(r.abs() < 1e-6, "p(end)/p_h = {r}");
    // Its plateau is the tension held before the disruption, built before it, not the mean of
    // the decayed tail (≈ 0 here).
    let p_h = held.plateau.expect("the tension before the disruption");
    let p_end = (held.p[0] + held.p[4] + held.p[8]) / 3.0;
    assert!(
        p_h > 0.0 && p_h > 1e3 * p_end.abs(),
        "p_h {p_h}, p(end) {p_end}"
    );
    assert!(held.t90.is_some_and(|t| t <= 10.0), "{:?}", held.t90);
    // Not disrupted before the end: no fraction.
    let mut never = scene;
    never.protocol = homeostat::scene::Protocol::Hold { duration: 10.0 };
    let run = homeostat::study::measure(never, Path::new(".")).unwrap();
    assert_eq!(run.residual_fraction, None);
    assert!(run.plateau.is_some_and(|p| p > 0.0), "{:?}", run.plateau);
}
