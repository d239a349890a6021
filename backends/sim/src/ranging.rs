//! Simulated ultrasonic range finders: a ray from each sensor's mount, cast against the room's
//! walls and the boxes, with Gaussian noise and random dropouts (no echo).
//!
//! A real sonar beam is a cone some 15–30° wide and returns the nearest surface in it; a ray is
//! the narrow-beam idealisation. It is enough for re-localisation in a cleared corner, where the
//! sensors face flat walls at near-normal incidence, and it makes a box in front of a wall
//! visible exactly where it stands.

use crate::contact::Obstacles;
use crate::settings::SimRangingSettings;
use bedside_runtime::pose::Pose;
use bedside_runtime::range_fix::SensorMount;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Distance along the ray from `(ox, oy)` in direction `angle` to the first wall or box.
pub(crate) fn cast(obstacles: &Obstacles, ox: f64, oy: f64, angle: f64) -> Option<f64> {
    let (dy, dx) = angle.sin_cos();
    let room = &obstacles.room;
    // From inside the room: the wall the ray leaves through.
    let along = |o: f64, d: f64, hi: f64| {
        if d > 1e-12 {
            Some((hi - o) / d)
        } else if d < -1e-12 {
            Some(-o / d)
        } else {
            None
        }
    };
    let wall = [along(ox, dx, room.width_mm), along(oy, dy, room.depth_mm)]
        .into_iter()
        .flatten()
        .filter(|t| *t >= 0.0)
        .min_by(f64::total_cmp);
    // Slab test per box.
    let boxes = obstacles.boxes.iter().filter_map(|b| {
        let slab = |o: f64, d: f64, lo: f64, hi: f64| -> Option<(f64, f64)> {
            if d.abs() < 1e-12 {
                (lo..=hi)
                    .contains(&o)
                    .then_some((f64::NEG_INFINITY, f64::INFINITY))
            } else {
                let (a, b) = ((lo - o) / d, (hi - o) / d);
                Some((a.min(b), a.max(b)))
            }
        };
        let (x0, x1) = slab(ox, dx, b.x_min_mm, b.x_max_mm)?;
        let (y0, y1) = slab(oy, dy, b.y_min_mm, b.y_max_mm)?;
        let (enter, exit) = (x0.max(y0), x1.min(y1));
        (enter <= exit && exit >= 0.0).then_some(enter.max(0.0))
    });
    wall.into_iter().chain(boxes).min_by(f64::total_cmp)
}

/// What a read returns before the device maps it to a [`bedside_runtime::hal::Range`] or error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Echo {
    Range(f64),
    /// No echo came back (a dropout, or nothing within range).
    Silent,
}

/// The sensors and their noise.
#[derive(Debug, Clone)]
pub(crate) struct Rangers {
    sensors: Vec<SensorMount>,
    noise: Option<Normal<f64>>,
    dropout: f64,
    rng: ChaCha8Rng,
}

impl Rangers {
    pub fn new(sensors: Vec<SensorMount>, settings: &SimRangingSettings) -> Self {
        Self {
            sensors,
            noise: (settings.noise_mm > 0.0)
                .then(|| Normal::new(0.0, settings.noise_mm).ok())
                .flatten(),
            dropout: settings.dropout.clamp(0.0, 1.0),
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
        }
    }

    pub fn count(&self) -> usize {
        self.sensors.len()
    }

    /// One reading of `sensor` (which must exist) with the robot truly at `pose`.
    pub fn read(&mut self, obstacles: &Obstacles, pose: &Pose, sensor: usize) -> Echo {
        let (ox, oy, angle) = self.sensors[sensor].ray(pose);
        if self.dropout > 0.0 && self.rng.random_bool(self.dropout) {
            return Echo::Silent;
        }
        match cast(obstacles, ox, oy, angle) {
            Some(d) => {
                let noise = self.noise.map_or(0.0, |n| n.sample(&mut self.rng));
                Echo::Range((d + noise).max(0.0))
            }
            None => Echo::Silent,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::BoxSettings;
    use bedside_runtime::settings::RoomSettings;

    fn room() -> Obstacles {
        Obstacles {
            room: RoomSettings {
                width_mm: 5000.0,
                depth_mm: 4000.0,
                obstacles: Vec::new(),
            },
            boxes: Vec::new(),
        }
    }

    #[test]
    fn rays_hit_the_walls_of_the_room() {
        let o = room();
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-9;
        assert!(close(cast(&o, 700.0, 700.0, std::f64::consts::PI), 700.0));
        assert!(close(cast(&o, 700.0, 700.0, 0.0), 4300.0));
        assert!(close(
            cast(&o, 700.0, 700.0, -std::f64::consts::FRAC_PI_2),
            700.0
        ));
        assert!(close(
            cast(&o, 700.0, 700.0, std::f64::consts::FRAC_PI_2),
            3300.0
        ));
    }

    #[test]
    fn a_box_in_the_way_is_hit_first_and_one_beside_the_ray_is_not() {
        let mut o = room();
        o.boxes.push(BoxSettings {
            name: "crate".into(),
            x_min_mm: 0.0,
            y_min_mm: 400.0,
            x_max_mm: 300.0,
            y_max_mm: 1000.0,
        });
        let d = cast(&o, 700.0, 700.0, std::f64::consts::PI).unwrap();
        assert!((d - 400.0).abs() < 1e-9, "{d}");
        let beside = cast(&o, 700.0, 1200.0, std::f64::consts::PI).unwrap();
        assert!((beside - 700.0).abs() < 1e-9, "{beside}");
    }

    #[test]
    fn noise_and_dropouts_are_seeded() {
        let settings = SimRangingSettings {
            noise_mm: 2.0,
            dropout: 0.2,
            seed: 7,
        };
        let sensors = vec![SensorMount {
            x_mm: 0.0,
            y_mm: 0.0,
            heading_rad: 0.0,
        }];
        let pose = Pose::from_degrees(700.0, 700.0, 180.0);
        let run = || {
            let mut r = Rangers::new(sensors.clone(), &settings);
            (0..200)
                .map(|_| r.read(&room(), &pose, 0))
                .collect::<Vec<_>>()
        };
        let (a, b) = (run(), run());
        assert_eq!(a, b);
        let silent = a.iter().filter(|e| **e == Echo::Silent).count();
        assert!((20..=60).contains(&silent), "{silent} dropouts of 200");
        let ranges: Vec<f64> = a
            .iter()
            .filter_map(|e| match e {
                Echo::Range(r) => Some(*r),
                Echo::Silent => None,
            })
            .collect();
        let mean = ranges.iter().sum::<f64>() / ranges.len() as f64;
        assert!((mean - 700.0).abs() < 1.0, "{mean}");
        assert!(ranges.iter().any(|r| (r - 700.0).abs() > 0.5));
    }
}
