//! `[routes]`: the straight legs known to be clear, and the shortest way along them.
//!
//! The platform only turns on the spot and drives straight, so a route is a polyline: a sequence
//! of nodes (the places, plus extra waypoints such as a hall corner) joined by legs that someone
//! has checked are free of furniture. A drive to a pose becomes one plan through the route's
//! nodes: the planner arrives at each intermediate node facing along the leg it came by (no final
//! turn there), and turns to the target's heading only at the end.
//!
//! **Getting onto the graph.** The robot joins the graph at the node nearest to where odometry
//! says it is, and leaves it at the node nearest the target. Places are nodes, so between places
//! those two lines have zero length; the only straight lines driven that no leg declares clear are
//! the way back onto the graph after a mission stopped between nodes (a bumper, a cancel) and the
//! last line to an explicit `go-to` pose.
//!
//! With no legs configured every straight line between two poses is taken as clear (an empty
//! room, the simulator tests), which is what the planner did before routes existed.

use crate::mission::{Mission, MissionError, Target};
use bedside_runtime::planner::Goal;
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::{Checker, Places, RoomSettings};
use bedside_runtime::text::{Escaped, MAX_NAME_CHARS, check_text};
use petgraph::algo::astar;
use petgraph::graph::{NodeIndex, UnGraph};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A point the robot may pass through that is not a destination.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaypointSettings {
    pub x_mm: f64,
    pub y_mm: f64,
}

/// `[routes]`: extra waypoints, and the clear legs between places and waypoints.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouteSettings {
    #[serde(default)]
    pub waypoints: BTreeMap<String, WaypointSettings>,
    /// Each leg joins two names (places or waypoints) by a straight line known to be clear.
    #[serde(default)]
    pub legs: Vec<[String; 2]>,
}

impl RouteSettings {
    /// Names every leg end that is not a place or a waypoint, waypoints that clash with a place
    /// or lie outside the room, and legs from a node to itself.
    pub fn check(
        &self,
        places: &Places,
        room: &RoomSettings,
        body_radius_mm: f64,
        c: &mut Checker,
    ) {
        for (name, w) in &self.waypoints {
            let key = format!("routes.waypoints.{}", Escaped(name));
            if let Err(e) = check_text(name, MAX_NAME_CHARS) {
                c.invalid(
                    &key,
                    "(its name)",
                    format!("a printable name, but the name {e}"),
                );
            } else if places.contains_key(name) {
                c.invalid(&key, name, "a name that is not also a place");
            } else if let Err(e) = room.check_target(w.x_mm, w.y_mm, 0.0, body_radius_mm) {
                // A waypoint is driven through like a place: the same footprint rule.
                c.invalid(
                    &key,
                    format!("({} mm, {} mm)", w.x_mm, w.y_mm),
                    format!("a point the robot's {body_radius_mm} mm footprint fits at, but {e}"),
                );
            }
        }
        let known = |n: &str| places.contains_key(n) || self.waypoints.contains_key(n);
        for (i, [a, b]) in self.legs.iter().enumerate() {
            for end in [a, b] {
                if !known(end) {
                    c.invalid(
                        format!("routes.legs[{i}]"),
                        format!("`{end}`"),
                        format!(
                            "names of places or waypoints (known: {})",
                            self.names(places)
                        ),
                    );
                }
            }
            if a == b {
                c.invalid(
                    format!("routes.legs[{i}]"),
                    format!("[{a}, {b}]"),
                    "a leg between two different nodes",
                );
            }
        }
    }

    fn names(&self, places: &Places) -> String {
        places
            .keys()
            .chain(self.waypoints.keys())
            .cloned()
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Within this distance of the node it joins the graph at, the robot counts as on it and
/// drives straight to the next node (nearly along the leg) rather than a few millimetres back.
const JOIN_TOLERANCE_MM: f64 = 50.0;

fn distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// A route for one drive: the nodes passed and the planner goals that drive it.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Names of the graph nodes passed, in order (empty without legs).
    pub via: Vec<String>,
    pub goals: Vec<Goal>,
}

struct Node {
    name: String,
    x_mm: f64,
    y_mm: f64,
}

/// The route graph built from `[places]` and `[routes]`.
pub struct RouteMap {
    nodes: Vec<Node>,
    graph: UnGraph<(), f64>,
}

impl RouteMap {
    /// Builds the graph. Leg ends that name nothing are skipped (configuration validation has
    /// already refused them; this never panics on input).
    pub fn new(places: &Places, routes: &RouteSettings) -> Self {
        let mut nodes: Vec<Node> = places
            .iter()
            .map(|(name, p)| Node {
                name: name.clone(),
                x_mm: p.x_mm,
                y_mm: p.y_mm,
            })
            .collect();
        nodes.extend(routes.waypoints.iter().map(|(name, w)| Node {
            name: name.clone(),
            x_mm: w.x_mm,
            y_mm: w.y_mm,
        }));
        let mut graph = UnGraph::<(), f64>::with_capacity(nodes.len(), routes.legs.len());
        for _ in &nodes {
            graph.add_node(());
        }
        let index = |name: &str| nodes.iter().position(|n| n.name == name);
        for [a, b] in &routes.legs {
            if let (Some(i), Some(j)) = (index(a), index(b)) {
                let length = (nodes[i].x_mm - nodes[j].x_mm).hypot(nodes[i].y_mm - nodes[j].y_mm);
                graph.add_edge(NodeIndex::new(i), NodeIndex::new(j), length);
            }
        }
        RouteMap { nodes, graph }
    }

    /// Whether routes are in use (some leg is configured).
    fn has_legs(&self) -> bool {
        self.graph.edge_count() > 0
    }

    fn nearest(&self, x_mm: f64, y_mm: f64) -> Option<NodeIndex> {
        self.nodes
            .iter()
            .enumerate()
            .min_by(|(_, a), (_, b)| {
                let da = (a.x_mm - x_mm).hypot(a.y_mm - y_mm);
                let db = (b.x_mm - x_mm).hypot(b.y_mm - y_mm);
                da.total_cmp(&db)
            })
            .map(|(i, _)| NodeIndex::new(i))
    }

    fn shortest(&self, from: NodeIndex, to: NodeIndex) -> Option<Vec<NodeIndex>> {
        astar(&self.graph, from, |n| n == to, |e| *e.weight(), |_| 0.0).map(|(_, path)| path)
    }

    /// The shortest route from `from` to `to` along the legs; `label` names the target in the
    /// error when it cannot be reached from where the robot is.
    pub fn route(&self, from: Pose, to: Pose, label: &str) -> Result<Route, MissionError> {
        if !self.has_legs() {
            return Ok(Route {
                via: Vec::new(),
                goals: vec![Goal::from(to)],
            });
        }
        let unreachable = || MissionError::Unreachable {
            place: label.to_string(),
        };
        let entry = self.nearest(from.x_mm, from.y_mm).ok_or_else(unreachable)?;
        let exit = self.nearest(to.x_mm, to.y_mm).ok_or_else(unreachable)?;
        let path = self.shortest(entry, exit).ok_or_else(unreachable)?;
        let position = |n: &NodeIndex| {
            let node = &self.nodes[n.index()];
            (node.x_mm, node.y_mm)
        };
        let mut nodes: &[NodeIndex] = &path;
        // Already at the entry node (where the last mission ended, give or take what odometry
        // left over): drive straight on to the next one instead of a few millimetres back to it.
        if let Some((first, rest)) = nodes.split_first()
            && distance(position(first), (from.x_mm, from.y_mm)) <= JOIN_TOLERANCE_MM
        {
            nodes = rest;
        }
        // The target is the exit node itself (a place): arrive there once, with its heading.
        if let Some((last, rest)) = nodes.split_last()
            && distance(position(last), (to.x_mm, to.y_mm)) < 1.0
        {
            nodes = rest;
        }
        let mut goals: Vec<Goal> = nodes
            .iter()
            .map(|n| {
                let (x_mm, y_mm) = position(n);
                Goal {
                    x_mm,
                    y_mm,
                    heading_rad: None,
                }
            })
            .collect();
        goals.push(Goal::from(to));
        Ok(Route {
            via: path
                .iter()
                .map(|n| self.nodes[n.index()].name.clone())
                .collect(),
            goals,
        })
    }

    /// Refuses a mission whose destinations are not connected to `home` (where the robot starts
    /// and where every route can be joined): it could never be carried out.
    pub fn check(&self, mission: &Mission, places: &Places) -> Result<(), MissionError> {
        if !self.has_legs() {
            return Ok(());
        }
        let home = self
            .nodes
            .iter()
            .position(|n| n.name == "home")
            .map(NodeIndex::new);
        let connected = |x: f64, y: f64| match (home, self.nearest(x, y)) {
            (Some(home), Some(node)) => self.shortest(home, node).is_some(),
            _ => false,
        };
        for name in mission.places() {
            if let Some(p) = places.get(name)
                && !connected(p.x_mm, p.y_mm)
            {
                return Err(MissionError::Unreachable {
                    place: name.to_string(),
                });
            }
        }
        if let Mission::GoTo {
            target: Target::Pose(p),
        } = mission
            && !connected(p.x_mm, p.y_mm)
        {
            return Err(MissionError::Unreachable {
                place: format!("{}", p.pose()),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_runtime::settings::PlaceSettings;

    fn places() -> Places {
        let mut p = Places::new();
        for (name, x, y) in [
            ("home", 700.0, 700.0),
            ("shelf", 2400.0, 3000.0),
            ("bedside", 3100.0, 1000.0),
            ("attic", 4000.0, 3000.0),
        ] {
            p.insert(
                name.into(),
                PlaceSettings {
                    x_mm: x,
                    y_mm: y,
                    heading_deg: 0.0,
                },
            );
        }
        p
    }

    fn routes() -> RouteSettings {
        let leg = |a: &str, b: &str| [a.to_string(), b.to_string()];
        RouteSettings {
            waypoints: [(
                "hall".to_string(),
                WaypointSettings {
                    x_mm: 1500.0,
                    y_mm: 1500.0,
                },
            )]
            .into(),
            legs: vec![
                leg("home", "hall"),
                leg("hall", "shelf"),
                leg("hall", "bedside"),
                // A long way round, never the shortest.
                leg("home", "bedside"),
                leg("bedside", "shelf"),
            ],
        }
    }

    fn pose_of(name: &str) -> Pose {
        places()[name].pose()
    }

    #[test]
    fn the_shortest_route_goes_through_the_waypoint() {
        let map = RouteMap::new(&places(), &routes());
        let route = map
            .route(pose_of("home"), pose_of("shelf"), "shelf")
            .unwrap();
        assert_eq!(route.via, vec!["home", "hall", "shelf"]);
        // Nodes are passed facing along the legs; only the end has a heading.
        assert!(
            route.goals[..route.goals.len() - 1]
                .iter()
                .all(|g| g.heading_rad.is_none())
        );
        assert_eq!(route.goals.last().unwrap().heading_rad, Some(0.0));
        // Starting on home and ending on the shelf: only the hall in between, then the shelf.
        assert_eq!(route.goals.len(), 2);
        assert_eq!((route.goals[0].x_mm, route.goals[0].y_mm), (1500.0, 1500.0));
        // home → bedside directly (2433 mm) beats home → hall → bedside (1131 + 1681 mm).
        let route = map
            .route(pose_of("home"), pose_of("bedside"), "bedside")
            .unwrap();
        assert_eq!(route.via, vec!["home", "bedside"]);
    }

    #[test]
    fn the_robot_joins_the_graph_at_the_nearest_node() {
        let map = RouteMap::new(&places(), &routes());
        let off_graph = Pose::new(1400.0, 1700.0, 1.0);
        let route = map.route(off_graph, pose_of("shelf"), "shelf").unwrap();
        assert_eq!(route.via, vec!["hall", "shelf"]);
    }

    #[test]
    fn unconnected_places_are_refused_and_no_legs_means_straight_lines() {
        let map = RouteMap::new(&places(), &routes());
        let attic = Mission::GoTo {
            target: Target::Place("attic".into()),
        };
        let refused = map.check(&attic, &places());
        assert!(
            matches!(&refused, Err(MissionError::Unreachable { place }) if place == "attic"),
            "{refused:?}"
        );
        assert!(
            map.route(pose_of("home"), pose_of("attic"), "attic")
                .is_err()
        );
        let fetch = Mission::Fetch {
            item: "water".into(),
            from: "shelf".into(),
            to: None,
        };
        map.check(&fetch, &places()).unwrap();

        let direct = RouteMap::new(&places(), &RouteSettings::default());
        direct.check(&attic, &places()).unwrap();
        let route = direct
            .route(pose_of("home"), pose_of("attic"), "attic")
            .unwrap();
        assert!(route.via.is_empty());
        assert_eq!(route.goals, vec![Goal::from(pose_of("attic"))]);
    }

    #[test]
    fn bad_legs_and_waypoints_are_named() {
        let mut r = routes();
        r.legs.push(["home".into(), "kitchen".into()]);
        r.legs.push(["hall".into(), "hall".into()]);
        r.waypoints.insert(
            "shelf".into(),
            WaypointSettings {
                x_mm: 1.0,
                y_mm: 1.0,
            },
        );
        let room = RoomSettings {
            width_mm: 5000.0,
            depth_mm: 4000.0,
            obstacles: Vec::new(),
        };
        let mut c = Checker::new();
        r.check(&places(), &room, 380.0, &mut c);
        let keys: Vec<_> = c.issues().iter().map(|i| i.to_string()).collect();
        assert_eq!(keys.len(), 3, "{keys:#?}");
        assert!(keys[0].contains("routes.waypoints.shelf"), "{keys:#?}");
        assert!(keys.iter().any(|k| k.contains("`kitchen`")), "{keys:#?}");
        assert!(
            keys.iter().any(|k| k.contains("two different nodes")),
            "{keys:#?}"
        );
    }

    #[test]
    fn a_waypoint_in_a_known_obstacle_or_with_an_unprintable_name_is_refused() {
        let mut r = routes();
        r.waypoints.insert(
            "in-bed".into(),
            WaypointSettings {
                x_mm: 4300.0,
                y_mm: 1000.0,
            },
        );
        r.waypoints.insert(
            "hall\u{1b}[2J".into(),
            WaypointSettings {
                x_mm: 1000.0,
                y_mm: 1000.0,
            },
        );
        let room = crate::testing::default_room();
        let mut c = Checker::new();
        r.check(&places(), &room, 380.0, &mut c);
        let keys: Vec<_> = c.issues().iter().map(|i| i.key.clone()).collect();
        assert_eq!(
            keys,
            ["routes.waypoints.hall\\u{1b}[2J", "routes.waypoints.in-bed"]
        );
    }
}
