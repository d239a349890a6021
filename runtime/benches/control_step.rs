//! One control cycle's pure work: a [`SegmentController`] step plus the odometry update, on the
//! paper's platform at cruise (the cost the sampler → command latency is made of, less the I/O).
//!
//! `cargo bench -p bedside-runtime --bench control_step`

use bedside_runtime::controller::{ControllerMode, SegmentController, Step};
use bedside_runtime::geometry::Geometry;
use bedside_runtime::odometry::Odometry;
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::{ControllerSettings, PlatformSettings};
use bedside_runtime::wheels::WheelPair;
use divan::Bencher;
use std::time::Duration;

fn main() {
    divan::main();
}

/// The sections of `config/default.toml` the bench runs on, read from the file itself.
#[derive(serde::Deserialize)]
struct Defaults {
    platform: PlatformSettings,
    controller: ControllerSettings,
}

fn defaults() -> Defaults {
    toml::from_str(include_str!("../../config/default.toml")).expect("config/default.toml reads")
}

fn controller(mode: ControllerMode) -> ControllerSettings {
    ControllerSettings {
        mode,
        ..defaults().controller
    }
}

const MODES: [ControllerMode; 3] = [
    ControllerMode::CrossCoupledPi,
    ControllerMode::CrossCoupledP,
    ControllerMode::Independent,
];

/// A segment far longer than the benchmark drives, so every step is a cruise step (the common
/// case), with the wheels slightly unequal so that the cross-coupling has an error to act on.
#[divan::bench(args = MODES)]
fn controller_step_and_odometry_update(bencher: Bencher, mode: ControllerMode) {
    let platform = defaults().platform;
    let params = controller(mode).params(&platform, 1.5, Duration::from_millis(50));
    let mut segment = SegmentController::new(params, WheelPair::splat(1_000_000_000));
    let geometry: Geometry = platform.geometry();
    let mut odometry = Odometry::new(geometry, Pose::new(0.0, 0.0, 0.0));
    let mut counts = WheelPair::new(0_i64, 0_i64);
    let mut cycle = 0_i64;
    bencher.bench_local(move || {
        cycle += 1;
        // 7 to 8 pulses per 50 ms sample: 300 mm/s on 2 mm pulses; the right wheel lags a pulse
        // every fourth sample.
        counts.left += 7 + cycle % 2;
        counts.right += 7 + cycle % 2 - i64::from(cycle % 4 == 0);
        let step = segment.step(divan::black_box(counts));
        let pose = odometry.update(divan::black_box(counts));
        divan::black_box((matches!(step, Step::Drive(_)), pose))
    });
}
