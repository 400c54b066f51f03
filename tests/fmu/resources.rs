//! The FMU's resources: `homeostat pack` ships the compiled scene presets as
//! `resources/scenes/NAME.toml` (the same texts as the repository's `scenes/`), networks
//! generated at pack time in `resources/networks/` that are bit-identical to what the generator
//! produces for those parameters, and the documentation; and the RVE material point gives
//! bitwise the same result whether it reads a shipped network or generates it.

use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::Matrix3;

use homeostat::fmi::variables::ParameterValues;
use homeostat::material_point::rve::shipped_network_name;
use homeostat::material_point::{MaterialPoint, ModelParameters, ParamValue, RveMaterialPoint};
use homeostat::network::Network;
use homeostat::package::{network_file_bytes, pack, PackOptions, ShippedNetwork};
use homeostat::scene::PRESETS;

/// The small shipped RVE: 40 µm at the default concentration and seed (319 nodes). (A 30 µm box
/// is too small for the generator's valency step at 1.5 mg/ml.)
fn small() -> ShippedNetwork {
    ShippedNetwork::small()
}

fn parameters(spec: &ShippedNetwork, resource_dir: Option<PathBuf>) -> ModelParameters {
    let mut p = ParameterValues::start()
        .to_model_parameters(resource_dir)
        .unwrap();
    p.set("edge_length", ParamValue::Real(spec.edge_length));
    p.set("concentration", ParamValue::Real(spec.concentration));
    p.set("seed", ParamValue::Integer(spec.seed as i32));
    p.set("internal_time_step", ParamValue::Real(1.0));
    p
}

fn f1() -> Matrix3<f64> {
    Matrix3::new(1.0, 0.01, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.02)
}

fn bits(m: &Matrix3<f64>) -> Vec<u64> {
    m.iter().map(|v| v.to_bits()).collect()
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn zip_entry(archive: &Path, name: &str) -> Vec<u8> {
    let mut z = zip::ZipArchive::new(std::fs::File::open(archive).unwrap()).unwrap();
    let mut f = z.by_name(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut out = Vec::new();
    f.read_to_end(&mut out).unwrap();
    out
}

#[test]
fn the_default_networks_are_the_fmu_default_rve_and_a_small_one() {
    let d = ShippedNetwork::fmu_default();
    assert_eq!((d.edge_length, d.concentration, d.seed), (100.0, 1.5, 1));
    assert_eq!(d.file_name(), "cube_100um_1.5mgml_seed1.json");
    assert_eq!(d.file_name(), shipped_network_name(100.0, 1.5, 1));
    assert_eq!(
        ShippedNetwork::small().file_name(),
        "cube_40um_1.5mgml_seed1.json"
    );
    assert_eq!(
        ShippedNetwork::parse("40, 1.5, 1").unwrap(),
        ShippedNetwork::small()
    );
    assert!(ShippedNetwork::parse("40,1.5").is_err());
    assert!(ShippedNetwork::parse("-1,1.5,1").is_err());
}

#[test]
fn the_presets_are_the_repository_scene_files() {
    // resources/scenes/ of the FMU is written from PRESETS: it equals scenes/ file for file.
    let mut files: Vec<(String, String)> = std::fs::read_dir(repo().join("scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| {
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect();
    files.sort();
    let mut presets: Vec<(String, String)> = PRESETS
        .iter()
        .map(|(n, t)| (n.to_string(), t.to_string()))
        .collect();
    presets.sort();
    assert_eq!(
        files.iter().map(|f| &f.0).collect::<Vec<_>>(),
        presets.iter().map(|p| &p.0).collect::<Vec<_>>(),
        "every scenes/*.toml must be a preset (src/scene.rs PRESETS) and vice versa"
    );
    assert_eq!(files, presets);
}

#[test]
fn the_shipped_networks_are_bit_identical_to_the_generator_output() {
    // both default networks: the FMU default RVE (4 958 nodes, about a second) and the small one
    for spec in homeostat::package::default_networks() {
        let generated = spec.generate().unwrap();
        let bytes = network_file_bytes(&generated).unwrap();
        assert_eq!(bytes, generated.to_json_string().into_bytes());
        let read = Network::from_json_str(std::str::from_utf8(&bytes).unwrap()).unwrap();
        // PartialEq on f64: exact equality of every coordinate, and the same topology
        assert_eq!(read, generated, "{}", spec.file_name());
        let exact = |n: &Network| {
            n.nodes
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(exact(&read), exact(&generated));
        assert_eq!(read.box_size, [spec.edge_length; 3]);
        // and the generator is deterministic: a second run gives the same file
        assert_eq!(
            network_file_bytes(&spec.generate().unwrap()).unwrap(),
            bytes,
            "{}",
            spec.file_name()
        );
    }
}

#[test]
fn pack_ships_presets_networks_and_documentation() {
    let so = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .join("libhomeostat.so");
    assert!(so.is_file(), "{}", so.display());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("Homeostat.fmu");
    let spec = small();
    let report = pack(&PackOptions {
        networks: vec![spec, spec],
        ..PackOptions::new(so, repo(), &out)
    })
    .unwrap();
    assert_eq!(report.networks.len(), 1, "duplicates are packed once");
    let entry = format!("resources/networks/{}", spec.file_name());
    for e in [
        "modelDescription.xml",
        "binaries/linux64/homeostat.so",
        "resources/networks/README",
        "documentation/index.html",
        "documentation/FMU.md",
        "documentation/SCENES.md",
        entry.as_str(),
    ] {
        assert!(
            report.entries.iter().any(|x| x == e),
            "{e} not in {:?}",
            report.entries
        );
    }
    for (name, text) in PRESETS {
        assert_eq!(
            zip_entry(&out, &format!("resources/scenes/{name}.toml")),
            text.as_bytes()
        );
    }
    let shipped = zip_entry(&out, &entry);
    assert_eq!(
        shipped,
        spec.generate().unwrap().to_json_string().into_bytes()
    );
    assert_eq!(
        zip_entry(&out, "documentation/FMU.md"),
        std::fs::read(repo().join("docs/FMU.md")).unwrap()
    );
    let readme = String::from_utf8(zip_entry(&out, "resources/networks/README")).unwrap();
    assert!(readme.contains(&spec.file_name()), "{readme}");
    let mut names = report.entries.clone();
    names.dedup();
    assert_eq!(names.len(), report.entries.len(), "duplicate entries");
}

#[test]
fn the_material_point_gives_bitwise_equal_results_with_and_without_the_shipped_network() {
    let spec = small();
    let net = spec.generate().unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("networks")).unwrap();
    std::fs::write(
        dir.path().join("networks").join(spec.file_name()),
        network_file_bytes(&net).unwrap(),
    )
    .unwrap();

    let step = |p: &ModelParameters| {
        let mut m = RveMaterialPoint::from_parameters(p).unwrap();
        let before = (m.stress_pk1(), m.tangent().unwrap());
        m.do_step(&f1(), 0.0, 1.0).unwrap();
        let state = m.simulation().solver.state.clone();
        (
            before,
            m.stress_pk1(),
            m.energy_density(),
            m.tangent().unwrap(),
            state,
        )
    };
    let generated = step(&parameters(&spec, None));
    let shipped = step(&parameters(&spec, Some(dir.path().to_path_buf())));
    assert!(
        generated.1[(2, 2)] > 0.0 && generated.1.iter().all(|v| v.is_finite()),
        "{}",
        generated.1
    );
    assert_eq!(bits(&generated.1), bits(&shipped.1), "P after one step");
    assert_eq!(
        generated.2.to_bits(),
        shipped.2.to_bits(),
        "W after one step"
    );
    assert_eq!(generated.0, shipped.0, "reference P and tangent");
    assert!(
        generated
            .3
            .iter()
            .zip(shipped.3.iter())
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "tangent"
    );
    // the node states agree bit for bit (the counters hold wall times, so compare the nodes)
    let node_bits = |s: &homeostat::state::RveState| {
        let mut b: Vec<u64> = s
            .nodes
            .positions
            .iter()
            .flat_map(|x| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
            .collect();
        b.extend(
            s.nodes
                .triads
                .iter()
                .flat_map(|q| q.coords.iter().map(|v| v.to_bits()).collect::<Vec<_>>()),
        );
        b
    };
    assert_eq!(
        node_bits(&generated.4),
        node_bits(&shipped.4),
        "node positions and triads"
    );

    // the shipped file is really what is read: a decoy under the same name changes the result
    let mut decoy = net.clone();
    let x = &mut decoy.nodes[0][0];
    *x += if *x < 0.5 * spec.edge_length {
        0.25
    } else {
        -0.25
    };
    let other = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(other.path().join("networks")).unwrap();
    decoy
        .write_json(other.path().join("networks").join(spec.file_name()))
        .unwrap();
    let decoyed = step(&parameters(&spec, Some(other.path().to_path_buf())));
    assert_ne!(
        bits(&decoyed.1),
        bits(&generated.1),
        "a shipped network must be read when present"
    );

    // ... but not by a scene whose annealing stops otherwise (the shipped networks are annealed
    // with the default rule): with the decoy in place, such a scene generates its own network,
    // so its P after the step is neither the decoy's nor the default network's.
    let default_text = PRESETS.iter().find(|(n, _)| *n == "default").unwrap().1;
    let key = ["rve".to_string(), "anneal_moves_per_node".to_string()];
    let text = homeostat::study::knob::set_key(default_text, &key, "5").unwrap();
    let scene = other.path().join("anneal5.toml");
    std::fs::write(&scene, text).unwrap();
    let mut p = parameters(&spec, Some(other.path().to_path_buf()));
    p.set("scene", ParamValue::String(scene.display().to_string()));
    let annealed5 = step(&p);
    assert!(annealed5.1.iter().all(|v| v.is_finite()));
    assert_ne!(
        bits(&annealed5.1),
        bits(&decoyed.1),
        "read the shipped file"
    );
    assert_ne!(bits(&annealed5.1), bits(&generated.1));
}
