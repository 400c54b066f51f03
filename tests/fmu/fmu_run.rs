//! `homeostat pack` + `fmu-run` end to end: pack the freshly built cdylib into a real .fmu (zip),
//! run it with fmu-run, and compare the CSV with the closed-form neo-Hookean stresses; an invalid
//! input must end the run with a non-zero exit code and the FMU's message on stderr.

use std::path::PathBuf;
use std::process::Command;

use homeostat::package::{pack, PackOptions};

fn packed_fmu() -> (tempfile::TempDir, PathBuf) {
    let exe = std::env::current_exe().unwrap();
    // the cdylib built together with the rlib this test links (deps/)
    let so = exe.parent().unwrap().join("libhomeostat.so");
    assert!(so.is_file(), "{}", so.display());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fmu").join("Homeostat.fmu");
    let report = pack(&PackOptions {
        // no networks: these tests use the neo-Hookean model (tests/fmu_resources.rs packs them)
        networks: Vec::new(),
        ..PackOptions::new(so, PathBuf::from(env!("CARGO_MANIFEST_DIR")), out.clone())
    })
    .unwrap();
    for e in [
        "modelDescription.xml",
        "binaries/linux64/homeostat.so",
        "documentation/index.html",
    ] {
        assert!(
            report.entries.iter().any(|x| x == e),
            "{e} in {:?}",
            report.entries
        );
    }
    assert!(report.entries.iter().any(|x| x.starts_with("resources/")));
    (dir, out)
}

#[test]
fn fmu_run_prints_the_analytic_uniaxial_response() {
    let (_dir, fmu) = packed_fmu();
    let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&fmu)
        .args([
            "--param",
            "model=neo-hookean",
            "--param",
            "neo_hookean.mu=1000",
            "--param",
            "neo_hookean.lambda=2000",
        ])
        .args([
            "--ramp",
            "F[1,1]=1:1.2",
            "--stop-time",
            "1",
            "--step",
            "0.25",
            "--output",
            "P[1,1],P[2,2],internal_steps",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8(out.stdout).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "time,P[1,1],P[2,2],internal_steps");
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 5);
    for (k, row) in rows.iter().enumerate().skip(1) {
        // the step ending at t_k used the ramp value at its left end t_{k-1}
        let lam = 1.0 + 0.2 * 0.25 * (k - 1) as f64;
        let p11 = 1000.0 * (lam - 1.0 / lam) + 2000.0 * lam.ln() / lam;
        assert!((row[0] - 0.25 * k as f64).abs() < 1e-12);
        assert!(
            (row[1] - p11).abs() <= 1e-9 * p11.abs().max(1.0),
            "row {k}: {row:?}"
        );
        assert!((row[2] - 2000.0 * lam.ln()).abs() <= 1e-9 * p11.abs().max(1.0));
        assert_eq!(row[3], 1.0);
    }
}

#[test]
fn fmu_run_reads_an_input_table() {
    let (dir, fmu) = packed_fmu();
    let csv = dir.path().join("in.csv");
    std::fs::write(
        &csv,
        "time,F[1,1],\"F[2,2]\"\n0,1,1\n0.5,1.1,0.95\n1,1.2,0.9\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&fmu)
        .args(["--param", "model=neo-hookean", "--input"])
        .arg(&csv)
        .args([
            "--stop-time",
            "1",
            "--step",
            "0.25",
            "--output",
            "P[1,1]",
            "--output",
            "P[2,2],P[3,3]",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    // the step ending at 0.75 used the table interpolated at 0.5: F = diag(1.1, 0.95, 1)
    let (a, b) = (1.1f64, 0.95f64);
    let lnj = (a * b).ln();
    let p11 = 1000.0 * (a - 1.0 / a) + 2000.0 * lnj / a;
    let p22 = 1000.0 * (b - 1.0 / b) + 2000.0 * lnj / b;
    assert!((rows[3][1] - p11).abs() < 1e-9 * p11.abs(), "{:?}", rows[3]);
    assert!((rows[3][2] - p22).abs() < 1e-9 * p22.abs(), "{:?}", rows[3]);
    assert!((rows[3][3] - 2000.0 * lnj).abs() < 1e-9 * p11.abs());
}

#[test]
fn fmu_run_fails_on_an_fmi_error_with_the_message() {
    let (_dir, fmu) = packed_fmu();
    let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&fmu)
        .args([
            "--param",
            "model=neo-hookean",
            "--ramp",
            "F[1,1]=1:-1",
            "--stop-time",
            "1",
            "--step",
            "0.1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("fmi2DoStep") && err.contains("det F"),
        "stderr: {err}"
    );
    // a model that cannot be built (the RVE with a missing network file) is reported
    let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&fmu)
        .args(["--param", "network_file=/nonexistent/net.json"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("network_file"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // unknown variables are refused before instantiation
    let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&fmu)
        .args(["--param", "nope=1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no variable named \"nope\""));
}

/// Requests that would run for ever, inputs that are not tables of finite increasing times, and
/// an endless file are refused up front with one line naming the option or the file, line and
/// column, and never a stack backtrace (even with RUST_BACKTRACE=1).
#[test]
fn fmu_run_refuses_unbounded_requests_and_bad_tables_in_one_line() {
    let (dir, fmu) = packed_fmu();
    let table = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let nan = table("nan.csv", "time,F[1,1]\n0,1\n# comment\nnan,1.1\n");
    let back = table("back.csv", "time,F[1,1]\n0,1\n0.5,1.1\n0.5,1.2\n");
    let inf = table("inf.csv", "time,F[1,1]\n0,1\n1,inf\n");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["--stop-time", "1e300", "--step", "1"],
            vec![
                "--stop-time 1e300 with --step 1 ",
                "communication steps",
                "at most 1e7",
            ],
        ),
        (
            vec!["--stop-time", "1", "--step", "1e-300"],
            vec![
                "--step 1e-300",
                "1.000e300 communication steps",
                "at most 1e7",
            ],
        ),
        (
            vec!["--input", &nan, "--stop-time", "1"],
            vec!["nan.csv:4, column 1 (time)", "not a finite number"],
        ),
        (
            vec!["--input", &back, "--stop-time", "1"],
            vec!["back.csv:4, column 1 (time)", "times must increase"],
        ),
        (
            vec!["--input", &inf, "--stop-time", "1"],
            vec!["inf.csv:3, column 2 (F[1,1])", "not a finite number"],
        ),
        (
            vec!["--input", "/dev/zero", "--stop-time", "1"],
            vec!["/dev/zero", "16 MiB"],
        ),
        (
            vec!["--ramp", "F[1,1]=1:nan"],
            vec!["--ramp", "NaN is not a finite number"],
        ),
    ];
    for (args, expected) in cases {
        let t = std::time::Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
            .arg(&fmu)
            .args(["--param", "model=neo-hookean"])
            .args(&args)
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap();
        assert!(t.elapsed().as_secs_f64() < 20.0, "{args:?}");
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        assert!(out.stdout.is_empty(), "{args:?}: no row before the check");
        let err = String::from_utf8_lossy(&out.stderr);
        for e in expected {
            assert!(err.contains(e), "{args:?}: expected {e:?} in {err}");
        }
        assert_eq!(err.lines().count(), 1, "{args:?}: one line, got {err}");
        assert!(
            err.starts_with("fmu-run: ") && !err.contains("acktrace"),
            "{err}"
        );
    }
}

/// Rewrites `fmu` into `out` with `edit` applied to each (name, bytes) entry (`None` drops it),
/// then `extra` entries appended.
fn rewrite_fmu(
    fmu: &std::path::Path,
    out: &std::path::Path,
    edit: impl Fn(&str, Vec<u8>) -> Option<Vec<u8>>,
    extra: &[(&str, Vec<u8>)],
) {
    use std::io::{Read, Write};
    let mut archive = zip::ZipArchive::new(std::fs::File::open(fmu).unwrap()).unwrap();
    let mut w = zip::ZipWriter::new(std::fs::File::create(out).unwrap());
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for i in 0..archive.len() {
        let mut e = archive.by_index(i).unwrap();
        if e.is_dir() {
            continue;
        }
        let name = e.name().unwrap().to_string();
        let mut bytes = Vec::new();
        e.read_to_end(&mut bytes).unwrap();
        if let Some(b) = edit(&name, bytes) {
            w.start_file(name.as_str(), opts).unwrap();
            w.write_all(&b).unwrap();
        }
    }
    for (name, b) in extra {
        w.start_file(*name, opts).unwrap();
        w.write_all(b).unwrap();
    }
    w.finish().unwrap();
}

/// An edit of an archive entry: (name, bytes) → new bytes, or `None` to drop it.
type Edit<'a> = dyn Fn(&str, Vec<u8>) -> Option<Vec<u8>> + 'a;

/// Temporary directories fmu-run unpacked to and left in `tmp`.
fn leftovers(tmp: &std::path::Path) -> Vec<String> {
    std::fs::read_dir(tmp)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("homeostat-fmu-"))
        .collect()
}

/// Corrupted FMUs are refused with the reason and the file, never with a signal: a truncated
/// shared library (it died of SIGBUS inside dlopen), one that is not ELF, a missing model
/// description, and zip bombs beyond the documented, overridable unpacking limits. The
/// temporary directory is removed on every error, and that of a killed process (a dead pid) at
/// the next start.
#[test]
fn corrupted_fmus_are_refused_with_the_reason_and_leave_no_temporary_directory() {
    let (dir, fmu) = packed_fmu();
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    // A directory of a process that no longer exists, and one of a live process (this one).
    let mut dead = Command::new("true").spawn().unwrap();
    let dead_pid = dead.id();
    dead.wait().unwrap();
    let stale = tmp.join(format!("homeostat-fmu-{dead_pid}-stale"));
    let live = tmp.join(format!("homeostat-fmu-{}-live", std::process::id()));
    std::fs::create_dir_all(stale.join("binaries")).unwrap();
    std::fs::create_dir_all(&live).unwrap();

    let so = "binaries/linux64/homeostat.so";
    let variant = |name: &str, edit: &Edit<'_>, extra: &[(&str, Vec<u8>)]| {
        let out = dir.path().join(name);
        rewrite_fmu(&fmu, &out, edit, extra);
        out
    };
    let truncated = variant(
        "truncated.fmu",
        &|n, b| {
            Some(if n == so {
                b[..b.len() / 2].to_vec()
            } else {
                b
            })
        },
        &[],
    );
    // Without section headers (their table is what a truncation loses first), the loadable
    // segments are what reach beyond the end.
    let segments = variant(
        "segments.fmu",
        &|n, mut b| {
            if n == so {
                b[40..48].fill(0); // e_shoff
                b[60..62].fill(0); // e_shnum
                b.truncate(b.len() / 2);
            }
            Some(b)
        },
        &[],
    );
    // A whole ELF file that dlopen refuses (a program, not a library): the loader's reason.
    let program = variant(
        "program.fmu",
        &|n, b| {
            Some(if n == so {
                std::fs::read("/bin/true").unwrap()
            } else {
                b
            })
        },
        &[],
    );
    let not_elf = variant(
        "not_elf.fmu",
        &|n, b| Some(if n == so { b"garbage".to_vec() } else { b }),
        &[],
    );
    let no_md = variant(
        "no_md.fmu",
        &|n, b| (n != "modelDescription.xml").then_some(b),
        &[],
    );
    let bomb = variant(
        "bomb.fmu",
        &|_, b| Some(b),
        &[("resources/zeros.bin", vec![0u8; 64 << 20])],
    );
    let cases: Vec<(&std::path::Path, Vec<&str>, Vec<&str>)> = vec![
        (
            &truncated,
            vec![],
            vec![
                "homeostat.so",
                "not a complete shared library",
                "section header table",
            ],
        ),
        (
            &segments,
            vec![],
            vec!["not a complete shared library", "loadable segment"],
        ),
        (&not_elf, vec![], vec!["homeostat.so", "no ELF header"]),
        // glibc's dlerror() text, passed on by libloading.
        (
            &program,
            vec![],
            vec!["homeostat.so: ", "cannot dynamically load"],
        ),
        (&no_md, vec![], vec!["modelDescription.xml", "No such file"]),
        (
            &bomb,
            vec![],
            vec![
                "\"resources/zeros.bin\"",
                "expands more than 200 times",
                "--max-unpack-ratio",
            ],
        ),
        (
            &bomb,
            vec![
                "--max-unpack-ratio",
                "1e6",
                "--max-unpacked-bytes",
                "50000000",
            ],
            vec!["beyond 50000000 bytes", "--max-unpacked-bytes"],
        ),
    ];
    for (path, extra, expected) in cases {
        let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
            .arg(path)
            .args(&extra)
            .args(["--param", "model=neo-hookean", "--stop-time", "1"])
            .env("TMPDIR", &tmp)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{}: killed by a signal? {err}",
            path.display()
        );
        for e in expected {
            assert!(
                err.contains(e),
                "{}: expected {e:?} in {err}",
                path.display()
            );
        }
        assert_eq!(err.lines().count(), 1, "{err}");
        assert_eq!(
            leftovers(&tmp),
            vec![live.file_name().unwrap().to_string_lossy().into_owned()],
            "{}: only the live process's directory may remain",
            path.display()
        );
    }
    // Raising the limits lets the large (but honest) FMU run.
    let out = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&bomb)
        .args([
            "--max-unpack-ratio",
            "1e6",
            "--param",
            "model=neo-hookean",
            "--stop-time",
            "1",
        ])
        .env("TMPDIR", &tmp)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(leftovers(&tmp).len(), 1);
}

/// Ctrl-C during a run removes the unpacked FMU and exits with 130.
#[test]
fn ctrl_c_removes_the_temporary_directory() {
    let (dir, fmu) = packed_fmu();
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fmu-run"))
        .arg(&fmu)
        .args([
            "--param",
            "model=neo-hookean",
            "--stop-time",
            "1e6",
            "--step",
            "1",
        ])
        .env("TMPDIR", &tmp)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first rows (the FMU is unpacked and stepping).
    let mut stdout = child.stdout.take().unwrap();
    let mut first = [0u8; 4096];
    let start = std::time::Instant::now();
    let mut got = 0;
    while got < first.len() {
        let n = std::io::Read::read(&mut stdout, &mut first[got..]).unwrap();
        assert!(n > 0 && start.elapsed().as_secs() < 60, "no output");
        got += n;
    }
    assert_eq!(leftovers(&tmp).len(), 1, "unpacked while running");
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    // Drain stdout so that the child is not blocked writing.
    std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(leftovers(&tmp).is_empty(), "{:?}", leftovers(&tmp));
}
