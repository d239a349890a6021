//! Strict configuration (issue 14, items 3, 8, 9 and 11), in process: each case the issue found
//! passing or misreported is refused with the key as the user wrote it.

mod common;

use bedside::settings::ConfigError;

use common::load_profile as load;

fn refusal(toml: &str) -> String {
    match load(toml) {
        Ok(_) => panic!("accepted: {toml}"),
        Err(e) => e.to_string(),
    }
}

/// The keys an invalid configuration names.
fn invalid_keys(toml: &str) -> Vec<String> {
    match load(toml) {
        Err(ConfigError::Invalid(issues)) => issues.into_iter().map(|i| i.key).collect(),
        other => panic!("{toml}: {other:?}"),
    }
}

#[test]
fn the_defaults_load() {
    load("").expect("the defaults are valid");
}

#[test]
fn a_startup_mission_with_a_misspelt_or_unknown_key_is_refused_naming_it() {
    let e = refusal(
        "[missions]\nstartup = [{ kind = \"fetch\", item = \"water\", from = \"shelf\", too = \"bedside\" }]\n",
    );
    assert!(
        e.contains("`missions.startup[0]`") && e.contains("unknown field `too`"),
        "{e}"
    );
    let e = refusal("[missions]\nstartup = [{ kind = \"home\" }, { kind = \"home\", foo = 1 }]\n");
    assert!(
        e.contains("`missions.startup[1]`") && e.contains("unknown field `foo`"),
        "{e}"
    );
}

/// The `config` crate printed `missions.startup[0]kind`.
#[test]
fn an_unknown_mission_kind_is_named_with_a_dotted_path() {
    let e = refusal("[missions]\nstartup = [{ kind = \"sleep\" }]\n");
    assert!(e.contains("`missions.startup[0].kind`"), "{e}");
    assert!(!e.contains("]kind"), "{e}");
}

#[test]
fn extra_elements_of_a_fixed_length_array_are_refused() {
    let e = refusal("[home]\nwall_directions_deg = [0.0, 90.0, 45.0]\n");
    assert!(
        e.contains("`home.wall_directions_deg`") && e.contains("invalid length 3"),
        "{e}"
    );
    let e = refusal("[routes]\nlegs = [[\"home\", \"hall\", \"shelf\"]]\n");
    assert!(e.contains("`routes.legs[0]`"), "{e}");
}

#[test]
fn values_out_of_range_are_refused_not_clamped_or_rounded() {
    assert_eq!(invalid_keys("[sim]\nstep_ms = 0.000001\n"), ["sim.step_ms"]);
    // A fraction where a whole number belongs was rounded (50.5 ms ran at 51 ms).
    let e = refusal("[sampler]\nperiod_ms = 50.5\n");
    assert!(
        e.contains("`sampler.period_ms`") && e.contains("50.5"),
        "{e}"
    );
    let e = refusal("[controller]\nsettle_ms = -1\n");
    assert!(e.contains("`controller.settle_ms`"), "{e}");
}

#[test]
fn a_number_too_large_for_toml_names_its_key() {
    let e = refusal("[sampler]\nperiod_ms = 99999999999999999999\n");
    assert!(
        e.contains("`sampler.period_ms`") && e.contains("line 2"),
        "{e}"
    );
    let e = refusal("[home]\nreadings = 99999999999\n");
    assert!(e.contains("`home.readings`"), "{e}");
}

#[test]
fn a_zero_period_is_one_error_without_a_spurious_wake_ahead() {
    assert_eq!(
        invalid_keys("[sampler]\nperiod_ms = 0\n"),
        ["sampler.period_ms"]
    );
}

#[test]
fn a_complete_profile_is_told_every_missing_section_at_once() {
    match load("inherit_defaults = false\n[sampler]\nperiod_ms = 50\n") {
        Err(ConfigError::MissingSections(sections)) => {
            for section in [
                "platform",
                "controller",
                "room",
                "places",
                "missions",
                "backend",
            ] {
                assert!(
                    sections.iter().any(|s| s == section),
                    "{section}: {sections:?}"
                );
            }
            assert!(!sections.iter().any(|s| s == "sampler"), "{sections:?}");
            // Optional sections are not demanded.
            for optional in ["routes", "api", "sim", "odrive", "linux"] {
                assert!(!sections.iter().any(|s| s == optional), "{sections:?}");
            }
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn places_and_startup_targets_outside_the_room_or_in_the_bed_are_refused() {
    assert_eq!(
        invalid_keys("[places]\ncot = { x_mm = 4300.0, y_mm = 1000.0, heading_deg = 0.0 }\n"),
        ["places.cot"]
    );
    let keys = invalid_keys(
        "[missions]\nstartup = [{ kind = \"go-to\", pose = { x_mm = 1e9, y_mm = -5.0, heading_deg = 0.0 } }]\n",
    );
    assert_eq!(keys, ["missions.startup[0].pose"]);
    assert_eq!(
        invalid_keys("[room]\nwidth_mm = 1e12\n")[0],
        "room.width_mm"
    );
}

#[test]
fn startup_items_and_fetches_to_their_source_are_refused_naming_the_field() {
    let long = "x".repeat(81);
    let keys = invalid_keys(&format!(
        "[missions]\nstartup = [{{ kind = \"fetch\", item = \"{long}\", from = \"shelf\" }}, \
         {{ kind = \"fetch\", item = \"tea\\u001b[31m\", from = \"shelf\" }}, \
         {{ kind = \"fetch\", item = \"tea\", from = \"bedside\" }}]\n"
    ));
    assert_eq!(
        keys,
        [
            "missions.startup[0].item",
            "missions.startup[1].item",
            "missions.startup[2].to"
        ]
    );
}

#[test]
fn an_obstacle_known_to_the_room_is_in_the_simulated_world_too() {
    let config = load("").unwrap();
    assert_eq!(
        config
            .room
            .obstacles
            .iter()
            .map(|o| o.name.as_str())
            .collect::<Vec<_>>(),
        ["bed", "shelf"]
    );
    let e = invalid_keys(
        "[[sim.boxes]]\nname = \"bed\"\nx_min_mm = 100.0\ny_min_mm = 100.0\nx_max_mm = 200.0\ny_max_mm = 200.0\n",
    );
    assert_eq!(e, ["sim.boxes[0].name"]);
}
