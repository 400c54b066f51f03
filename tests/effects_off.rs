//! A scene that does not enable an effect pays nothing for it: the effect's code is never
//! called and none of its state exists. One test in its own process, since the evidence is a
//! process-wide call counter of the drag module.

use std::sync::atomic::Ordering;

use homeostat::effects::drag;
use homeostat::rve;
use homeostat::scene::Scene;
use homeostat::simulation::Simulation;
use nalgebra::Vector3;

const PROTOCOL: &str = r#"
[protocol]
kind = "simple_shear"
component = [1, 3]
amount = 0.02
duration = 2.0
[solver]
time_step = 1.0
"#;

#[test]
fn a_scene_without_drag_calls_no_drag_code_and_holds_no_drag_state() {
    let g = rve::random_geometry(40, Vector3::new(12.0, 12.0, 12.0), 4, 3);
    let before = drag::CALLS.load(Ordering::SeqCst);
    let scene = Scene::from_toml_str(PROTOCOL, "off.toml").unwrap();
    let mut off = Simulation::new(scene, &g).unwrap();
    off.advance(2.0).unwrap();
    off.solver.tangent().unwrap();
    let _ = off.checkpoint();
    assert_eq!(drag::CALLS.load(Ordering::SeqCst), before, "drag code ran in a scene without drag");
    assert!(off.solver.rve.effects.is_empty());
    assert!(off.checkpoint().effects.is_empty());
    assert!(off.effect_counters().is_empty());

    // The same scene with drag enabled does call it (the counter can fail the test above).
    let text = format!("[effects.drag]\nviscosity = 6.9e-4\n{PROTOCOL}");
    let scene = Scene::from_toml_str(&text, "on.toml").unwrap();
    let mut on = Simulation::new(scene, &g).unwrap();
    on.advance(2.0).unwrap();
    assert!(drag::CALLS.load(Ordering::SeqCst) > before);
    let counters = on.effect_counters();
    assert_eq!(counters[0].0, "drag.steps");
    assert_eq!(counters[0].1, 2);
    assert!(counters[1].1 >= 2, "{counters:?}");
}
