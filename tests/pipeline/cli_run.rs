//! `homeostat run`: the outputs a run writes, resuming from a checkpoint reproduces the
//! uninterrupted run, Ctrl-C leaves a checkpoint and a clean exit, bad scenes fail with the file
//! and line.

use std::path::Path;
use std::process::Command;

use homeostat::model;
use homeostat::network::{Fiber, Network};
use homeostat::output::csv::read_csv;
use nalgebra::Vector3;

fn write_network(dir: &Path) {
    write_geometry(
        dir,
        &model::random_geometry(40, Vector3::new(12.0, 12.0, 12.0), 4, 11),
    );
}

/// Writes `g` as the network file `net.json` in `dir`.
fn write_geometry(dir: &Path, g: &model::RveGeometry) {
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
}

fn scene(dir: &Path, duration: f64, dt: f64) -> std::path::PathBuf {
    let text = format!(
        r#"description = "cli test"
[rve]
network_file = "net.json"
[effects.drag]
viscosity = 6.9e-4
[protocol]
kind = "uniaxial_stress"
axis = 3
strain = 0.01
duration = {duration}
[solver]
time_step = {dt}
[output]
vtk_every = 2
"#
    );
    let path = dir.join("scene.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn homeostat(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn a_run_writes_series_plots_snapshots_and_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    write_network(dir.path());
    let s = scene(dir.path(), 4.0, 1.0);
    let out = dir.path().join("out");
    let r = homeostat(&[
        "run",
        s.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let rows = read_csv(out.join("series.csv")).unwrap();
    assert_eq!(rows.len(), 5, "initial row + one per step");
    assert_eq!(rows[0].time, 0.0);
    assert_eq!(rows[4].time, 4.0);
    assert!((rows[4].f[(2, 2)] - 1.01).abs() < 1e-14);
    assert!(rows[4].p[(2, 2)] > 0.0 && rows[4].p[(0, 0)].abs() < 1e-6 * rows[4].p[(2, 2)]);
    assert!(
        rows.windows(2).all(|w| w[1].p[(2, 2)] > w[0].p[(2, 2)]),
        "tension grows with the stretch"
    );
    assert_eq!(rows[4].effect_outputs[0].0, "drag.steps");
    for f in [
        "stress_time.png",
        "stress_strain.png",
        "rve.pvd",
        "checkpoint.bin",
        "network.json",
        "scene.toml",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    assert!(
        !out.join("displacement_profile.csv").exists(),
        "no cells, no displacement profile"
    );
    let png = std::fs::read(out.join("stress_strain.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    // Snapshots: initial, steps 2 (vtk_every) and the final one.
    let pvd = std::fs::read_to_string(out.join("rve.pvd")).unwrap();
    assert_eq!(pvd.matches("<DataSet").count(), 3, "{pvd}");
    assert!(out.join("vtk/rve_000000.vtu").is_file() && out.join("vtk/rve_000004.vtu").is_file());
}

#[test]
fn resuming_reproduces_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    write_network(dir.path());
    let s = scene(dir.path(), 4.0, 1.0);
    let (full, part) = (dir.path().join("full"), dir.path().join("part"));
    let r = homeostat(&[
        "run",
        s.to_str().unwrap(),
        "-o",
        full.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let r = homeostat(&[
        "run",
        s.to_str().unwrap(),
        "-o",
        part.to_str().unwrap(),
        "--quiet",
        "--until",
        "2",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(read_csv(part.join("series.csv")).unwrap().len(), 3);
    let r = homeostat(&[
        "run",
        s.to_str().unwrap(),
        "-o",
        part.to_str().unwrap(),
        "--quiet",
        "--resume",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let (a, b) = (
        read_csv(full.join("series.csv")).unwrap(),
        read_csv(part.join("series.csv")).unwrap(),
    );
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.step, x.time.to_bits()), (y.step, y.time.to_bits()));
        assert_eq!(x.f, y.f);
        assert_eq!(x.p, y.p, "P differs at step {}", x.step);
        assert_eq!(x.energy_density.to_bits(), y.energy_density.to_bits());
        assert_eq!(x.effect_outputs, y.effect_outputs);
    }
}

#[test]
fn ctrl_c_writes_a_checkpoint_and_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    write_network(dir.path());
    let s = scene(dir.path(), 2000.0, 1.0);
    let out = dir.path().join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args([
            "run",
            s.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let series = out.join("series.csv");
    let start = std::time::Instant::now();
    while read_csv(&series).map(|r| r.len()).unwrap_or(0) < 3 {
        assert!(start.elapsed().as_secs() < 120, "the run made no progress");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let c = homeostat::simulation::Checkpoint::read(&out.join("checkpoint.bin")).unwrap();
    let net = homeostat::network::Network::read_json(out.join("network.json")).unwrap();
    let mut sim = homeostat::simulation::Simulation::new(
        c.scene.clone(),
        &homeostat::model::RveGeometry::from_network(&net),
    )
    .unwrap();
    sim.restore(&c).unwrap();
    let step = sim.step_index();
    assert!((2..2000).contains(&step), "checkpoint at step {step}");
    let rows = read_csv(&series).unwrap();
    assert_eq!(
        rows.last().unwrap().step,
        step,
        "series ends at the checkpoint"
    );
}

#[test]
fn a_bad_scene_fails_with_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[solver]\ntime_step = -1.0\n").unwrap();
    let r = homeostat(&[
        "run",
        path.to_str().unwrap(),
        "-o",
        dir.path().join("o").to_str().unwrap(),
    ]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("bad.toml:2") && err.contains("solver.time_step"),
        "{err}"
    );
}

/// An absurd RAYON_NUM_THREADS is an error naming it, at once (it panicked with
/// ThreadPoolBuildError after 40 s of spawning threads).
#[test]
fn an_absurd_thread_count_is_refused_naming_rayon_num_threads() {
    for v in ["100000", "many"] {
        let t = std::time::Instant::now();
        let r = Command::new(env!("CARGO_BIN_EXE_homeostat"))
            .args([
                "generate",
                "--concentration",
                "1",
                "--edge",
                "20",
                "-o",
                "/dev/null",
            ])
            .env("RAYON_NUM_THREADS", v)
            .output()
            .unwrap();
        assert!(t.elapsed().as_secs_f64() < 5.0);
        assert_eq!(r.status.code(), Some(1));
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(
            err.contains("RAYON_NUM_THREADS") && !err.contains("panicked"),
            "{err}"
        );
    }
}

/// NaN and infinite numbers on the command line are refused by the parser, naming the option.
#[test]
fn non_finite_numbers_on_the_command_line_are_refused() {
    for args in [
        vec![
            "generate",
            "--concentration",
            "1",
            "--edge",
            "20",
            "--energy-threshold",
            "nan",
            "-o",
            "/dev/null",
        ],
        vec![
            "generate",
            "--concentration",
            "inf",
            "--edge",
            "20",
            "-o",
            "/dev/null",
        ],
        vec!["run", "scene.toml", "-o", "/tmp/never", "--until", "NaN"],
    ] {
        let r = homeostat(&args);
        assert_eq!(r.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains("not a finite number"), "{args:?}: {err}");
    }
}

/// A second run into the directory of a completed one is refused, the results untouched, unless
/// `--force` (or `--resume`) says so.
#[test]
fn a_completed_run_is_not_overwritten_without_force() {
    let dir = tempfile::tempdir().unwrap();
    write_network(dir.path());
    let s = scene(dir.path(), 2.0, 1.0);
    let out = dir.path().join("out");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "run",
            s.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--quiet",
        ];
        args.extend_from_slice(extra);
        homeostat(&args)
    };
    assert!(run(&[]).status.success());
    let series = std::fs::read(out.join("series.csv")).unwrap();
    let checkpoint = std::fs::read(out.join("checkpoint.bin")).unwrap();
    let r = run(&[]);
    assert_eq!(r.status.code(), Some(1));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("not empty") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(std::fs::read(out.join("series.csv")).unwrap(), series);
    assert_eq!(
        std::fs::read(out.join("checkpoint.bin")).unwrap(),
        checkpoint
    );
    let r = run(&["--force"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    // The same run again (only the wall-time column differs).
    assert_eq!(
        read_csv(out.join("series.csv")).unwrap().len(),
        series.iter().filter(|&&b| b == b'\n').count() - 1
    );
}

/// Every file under `dir` with its bytes (relative paths, sorted).
fn tree(dir: &Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// `--force` over a completed run writes the new run beside it and swaps it in only on
/// completion: a run that fails in step 1, or is killed, leaves every file of the completed run
/// byte-identical; a run that completes replaces it and leaves no sibling behind.
#[test]
fn a_forced_run_that_fails_or_is_killed_leaves_the_completed_run_intact() {
    let dir = tempfile::tempdir().unwrap();
    write_network(dir.path());
    let s = scene(dir.path(), 2.0, 1.0);
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    let r = homeostat(&["run", s.to_str().unwrap(), "-o", o, "--quiet"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let before = tree(&out);
    assert!(
        before.len() >= 8,
        "{:?}",
        before.iter().map(|f| &f.0).collect::<Vec<_>>()
    );

    // Fails in step 1: a shear of 1000 in one step is refused (principal stretch bound).
    let failing = dir.path().join("failing.toml");
    std::fs::write(
        &failing,
        "[rve]\nnetwork_file = \"net.json\"\n[protocol]\nkind = \"simple_shear\"\namount = 1e3\nduration = 1.0\n[solver]\ntime_step = 1.0\n",
    )
    .unwrap();
    let r = homeostat(&[
        "run",
        failing.to_str().unwrap(),
        "-o",
        o,
        "--quiet",
        "--force",
    ]);
    assert_eq!(r.status.code(), Some(1));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("stretch")
            && err.contains("is untouched")
            && err.contains(".out.homeostat-new-"),
        "{err}"
    );
    assert!(
        tree(&out) == before,
        "a failed forced run changed the completed run"
    );
    // The failed run's outputs are kept beside it, where the message says.
    let kept: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().contains(".out.homeostat-new-"))
        .collect();
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(err.contains(&*kept[0].to_string_lossy()), "{err}");
    assert!(kept[0].join("checkpoint.bin").is_file());
    std::fs::remove_dir_all(&kept[0]).unwrap();

    // Killed (SIGKILL cannot be caught) in the middle of a long forced run.
    let long = scene(dir.path(), 2000.0, 1.0);
    let mut child = Command::new(env!("CARGO_BIN_EXE_homeostat"))
        .args(["run", long.to_str().unwrap(), "-o", o, "--quiet", "--force"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let staging = dir
        .path()
        .join(format!(".out.homeostat-new-{}", child.id()));
    let start = std::time::Instant::now();
    while read_csv(staging.join("series.csv")).map_or(0, |r| r.len()) < 3 {
        assert!(start.elapsed().as_secs() < 120, "the run made no progress");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        tree(&out) == before,
        "a killed forced run changed the completed run"
    );
    std::fs::remove_dir_all(&staging).unwrap();

    // A forced run that completes replaces the previous one, and leaves no sibling.
    let s3 = scene(dir.path(), 3.0, 1.0);
    let r = homeostat(&["run", s3.to_str().unwrap(), "-o", o, "--quiet", "--force"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(read_csv(out.join("series.csv")).unwrap().len(), 4);
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("homeostat-"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// A run with cells ends with the E6 profile: every fiber node (network nodes and one interior
/// node per quadratic fiber) in one shell, and the cell's pull has moved some of them.
#[test]
fn a_run_with_cells_writes_the_displacement_profile_around_them() {
    let dir = tempfile::tempdir().unwrap();
    let g = super::cells::network();
    write_geometry(dir.path(), &g);
    let scene = dir.path().join("cells.toml");
    let text = format!(
        "[rve]\nnetwork_file = \"net.json\"\n[output]\nplots = false\n{}",
        super::cells::CELLS
    );
    std::fs::write(&scene, text).unwrap();
    let out = dir.path().join("out");
    let r = homeostat(&[
        "run",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        stderr.contains("matrix displacement around the cells"),
        "{stderr}"
    );
    let text = std::fs::read_to_string(out.join("displacement_profile.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("r_lo_um,r_hi_um,nodes,mean_u_um,max_u_um")
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let nodes: f64 = rows.iter().map(|r| r[2]).sum();
    assert_eq!(nodes as usize, g.nodes.len() + g.fibers.len());
    assert!(rows.iter().any(|r| r[2] > 0.0 && r[3] > 1e-3), "{text}");
    assert!(
        rows.windows(2).all(|w| w[1][0] == w[0][1]),
        "contiguous shells"
    );
}
