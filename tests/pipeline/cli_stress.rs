//! `homeostat stress` end to end: the JSON it prints agrees with the library, and bad input
//! gives a non-zero exit with a one-line message.

use std::process::Command;

use nalgebra::{Matrix3, Vector3};

use homeostat::beam::BeamSection;
use homeostat::control::RveSolver;
use homeostat::effects::Effects;
use homeostat::model::{self, Discretisation, RveGeometry};
use homeostat::network::{Fiber, Network};
use homeostat::newton::NewtonConfig;
use homeostat::rve::Rve;

fn network_file(dir: &std::path::Path) -> (std::path::PathBuf, RveGeometry) {
    let g = model::random_geometry(24, Vector3::new(12.0, 12.0, 12.0), 3, 21);
    let net = Network {
        box_size: [12.0; 3],
        nodes: g.nodes.iter().map(|x| [x.x, x.y, x.z]).collect(),
        fibers: g
            .fibers
            .iter()
            .map(|&(a, b, shift)| Fiber { a, b, shift })
            .collect(),
        generator: None,
    };
    let path = dir.join("net.json");
    net.write_json(&path).unwrap();
    (
        path,
        RveGeometry::from_network(&Network::read_json(dir.join("net.json")).unwrap()),
    )
}

#[test]
fn stress_command_prints_the_library_result() {
    let dir = std::env::temp_dir().join(format!("homeostat-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (path, g) = network_file(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args(["stress", "--network"])
        .arg(&path)
        .args([
            "--F",
            "1.02 0 0.01 0 0.99 0 0 0 1.01",
            "--steps",
            "2",
            "--tangent",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p: Vec<f64> = v["P"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let t = v["tangent"].as_array().unwrap();
    assert_eq!(p.len(), 9);
    assert_eq!(v["sigma"].as_array().unwrap().len(), 9);
    assert_eq!(t.len(), 81);
    assert_eq!(v["converged"], serde_json::json!(true));
    assert!(v["newton_iterations"].as_u64().unwrap() > 0);
    let f = Matrix3::new(1.02, 0.0, 0.01, 0.0, 0.99, 0.0, 0.0, 0.0, 1.01);
    let rve = Rve::new(
        &g,
        BeamSection::collagen(),
        Discretisation::default(),
        Effects::new(),
        0,
    )
    .unwrap();
    let mut s = RveSolver::new(rve, NewtonConfig::network());
    s.deform_to(&f, 2).unwrap();
    let pl = s.stress().unwrap();
    for k in 0..9 {
        assert!(
            (p[k] - pl[(k / 3, k % 3)]).abs() <= 1e-9 * pl.amax(),
            "P[{k}] {} vs {}",
            p[k],
            pl[(k / 3, k % 3)]
        );
    }
    assert!(
        (v["energy"].as_f64().unwrap() - s.energy().unwrap()).abs() <= 1e-9 * s.energy().unwrap()
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn stress_command_rejects_bad_input_with_one_line() {
    let dir = std::env::temp_dir().join(format!("homeostat-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (path, _) = network_file(&dir);
    for (f, needle) in [
        ("1 0 0 0 1 0 0 0", "9 numbers"),
        ("-1 0 0 0 1 0 0 0 1", "det F"),
        ("1 0 0 0 nan 0 0 0 1", "F[2,2]"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_homeostat"))
            .args(["stress", "--network"])
            .arg(&path)
            .args(["--F", f])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{err}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args([
            "stress",
            "--network",
            "/nonexistent.json",
            "--F",
            "1 0 0 0 1 0 0 0 1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    std::fs::remove_dir_all(&dir).ok();
}

/// A billion load steps is refused at once by the argument parser, naming the option and the cap
/// (it ran for days without a word); a user error carries no stack backtrace even with
/// RUST_BACKTRACE=1.
#[test]
fn absurd_load_step_counts_are_refused_at_once_without_a_backtrace() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = network_file(dir.path());
    for (steps, code, needles) in [
        ("1000000000", 2, vec!["--steps", "1000000000", "10000000"]),
        ("0", 2, vec!["--steps", "from 1"]),
    ] {
        let t = std::time::Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_homeostat"))
            .args(["stress", "--network"])
            .arg(&path)
            .args(["--F", "1 0 0 0 1 0 0 0 1.01", "--steps", steps])
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap();
        assert!(t.elapsed().as_secs_f64() < 5.0);
        assert_eq!(out.status.code(), Some(code), "--steps {steps}");
        let err = String::from_utf8_lossy(&out.stderr);
        for n in needles {
            assert!(err.contains(n), "{n:?} in {err}");
        }
    }
    // A user error past the parser (a network file that is not one): one line, no backtrace.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args(["stress", "--network"])
        .arg(&bad)
        .args(["--F", "1 0 0 0 1 0 0 0 1"])
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("bad.json") && !err.contains("acktrace"),
        "{err}"
    );
}
