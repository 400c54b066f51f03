//! A scene that does not enable an effect pays nothing for it: the effect's code is never
//! called and none of its state exists. The evidence is each effect module's call counter,
//! counted per thread (the effects are called on the thread that steps the simulation), so the
//! test holds beside other tests running the same effects on other threads.

use homeostat::effects::{crosslinkers, drag, tether};
use homeostat::model;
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
fn a_scene_without_an_effect_calls_none_of_its_code_and_holds_none_of_its_state() {
    let g = model::random_geometry(40, Vector3::new(12.0, 12.0, 12.0), 4, 3);
    let before = (drag::calls(), tether::calls(), crosslinkers::calls());
    let scene = Scene::from_toml_str(PROTOCOL, "off.toml").unwrap();
    let mut off = Simulation::new(scene, &g).unwrap();
    off.advance(2.0).unwrap();
    off.solver.tangent().unwrap();
    let c = off.checkpoint().unwrap();
    off.restore(&c).unwrap();
    assert_eq!(
        (drag::calls(), tether::calls(), crosslinkers::calls()),
        before,
        "effect code ran in a scene without effects"
    );
    assert!(off.solver.rve.effects().is_empty());
    assert!(off.solver.state.effects.is_empty());
    assert!(off.effect_outputs().is_empty());
    assert_eq!(
        off.solver.rve.num_nodes(),
        off.solver.rve.model.num_fiber_nodes,
        "no effect points"
    );
    assert_eq!(
        off.solver.rve.workspace_counters().search_builds,
        0,
        "no spatial search"
    );
    assert!(
        off.solver.rve.effect_seconds().is_empty(),
        "no effect timed"
    );
    assert_eq!(off.solver.rve.workspace_counters().search_seconds, 0.0);

    // The same scene with each effect enabled does call it (the counters can fail the test above).
    for (table, calls) in [
        (
            "[effects.drag]\nviscosity = 6.9e-4\n",
            drag::calls as fn() -> u64,
        ),
        ("[effects.tether]\n", tether::calls),
        ("[effects.crosslinkers]\n", crosslinkers::calls),
    ] {
        let before = calls();
        let scene = Scene::from_toml_str(&format!("{table}{PROTOCOL}"), "on.toml").unwrap();
        let mut on = Simulation::new(scene, &g).unwrap();
        on.advance(2.0).unwrap();
        assert!(calls() > before, "{table}");
        assert_eq!(on.solver.state.effects.len(), 1);
        // Its time is accounted under its own name: begin_step at every step, forces at every
        // Newton iterate.
        let seconds = on.solver.rve.effect_seconds();
        assert_eq!(seconds.len(), 1);
        assert_eq!(seconds[0].0, on.solver.rve.effect_names()[0]);
        assert!(
            seconds[0].1.begin_step > 0.0 && seconds[0].1.assemble > 0.0,
            "{table}: {seconds:?}"
        );
    }
    let scene = Scene::from_toml_str(
        &format!("[effects.drag]\nviscosity = 6.9e-4\n{PROTOCOL}"),
        "on.toml",
    )
    .unwrap();
    let mut on = Simulation::new(scene, &g).unwrap();
    on.advance(2.0).unwrap();
    let outputs = on.effect_outputs();
    assert_eq!(outputs[0], ("drag.steps".to_string(), 2.0));
    assert!(outputs[1].1 >= 2.0, "{outputs:?}");
}
