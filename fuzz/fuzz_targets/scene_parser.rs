//! The scene parser: any text is a validated scene or an error naming a line, never a panic; an
//! accepted scene round-trips through TOML and bounds its run (stop time / time step ≤ the cap).
#![no_main]
use homeostat::scene::Scene;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // A run's parser: everything an FMU's scene is checked for, and the run's length.
    match Scene::from_toml_str_for_run(text, "fuzz.toml") {
        Ok(scene) => {
            let steps = scene.stop_time() / scene.solver.time_step;
            assert!(steps <= homeostat::control::MAX_INTERNAL_STEPS as f64 + 1.0);
            let again = scene
                .to_toml_string()
                .expect("an accepted scene serialises");
            let back = Scene::from_toml_str(&again, "again.toml").expect("and parses back");
            assert_eq!(back, scene);
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
