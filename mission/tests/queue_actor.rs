//! The mission queue actor on its own, on tokio's paused clock: a channel-backed fake of the
//! motion it drives through ([`Drive`]), the real odometer fed by a samples channel nobody
//! writes to, and the real motion authority's machine behind a small fake of its actor
//! ([`Authority`]) — the test applies events to it as the interfaces would. Each test drives the
//! queue through its handle and checks what it told the fake, what it answered, and what it left
//! in the store.

use bedside_mission::policy::HomePolicy;
use bedside_mission::{
    Authority, ConfirmBy, Drive, Mission, MissionHandle, MissionId, MissionState, MissionStore,
    Priority, QueueConfig, QueueParts, QueueState, Submitted, Target, spawn_mission_queue,
};
use bedside_runtime::actors::Fault;
use bedside_runtime::actors::authority::{AuthorityError, AuthorityView};
use bedside_runtime::actors::motion::{MotionError, MotionEvent};
use bedside_runtime::actors::navigator::DriveOutcome;
use bedside_runtime::actors::odometer::spawn_odometer;
use bedside_runtime::arrival::OffTarget;
use bedside_runtime::authority::{DurableStops, Event, MotionAuthority, Restart};
use bedside_runtime::geometry::Geometry;
use bedside_runtime::planner::Goal;
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::{PlaceSettings, Places, RoomBounds, RoomSettings};
use std::path::Path;
use std::sync::Arc;
use std::sync::Mutex;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;

/// What the queue asked of the motion.
#[derive(Debug)]
enum Call {
    /// A drive; the test answers it (or drops the answer to see the queue drop the drive).
    Drive {
        goals: Vec<Goal>,
        reply: oneshot::Sender<Result<DriveOutcome, MotionError>>,
    },
    Halt,
}

/// A [`Drive`] that hands every call to the test.
struct FakeDrive {
    calls: mpsc::UnboundedSender<Call>,
    segments: broadcast::Sender<MotionEvent>,
}

#[async_trait::async_trait]
impl Drive for FakeDrive {
    async fn drive(&self, goals: &[Goal]) -> Result<DriveOutcome, MotionError> {
        let (reply, answer) = oneshot::channel();
        let _ = self.calls.send(Call::Drive {
            goals: goals.to_vec(),
            reply,
        });
        answer.await.unwrap_or(Err(MotionError::Stopped))
    }

    async fn halt(&self) -> Result<(), MotionError> {
        let _ = self.calls.send(Call::Halt);
        Ok(())
    }

    fn segment_events(&self) -> broadcast::Receiver<MotionEvent> {
        self.segments.subscribe()
    }

    fn off_target(&self) -> OffTarget {
        OffTarget::Warn
    }
}

/// The real authority machine, published as its actor would publish it.
struct FakeAuthority {
    machine: Mutex<MotionAuthority>,
    view: watch::Sender<AuthorityView>,
}

impl FakeAuthority {
    fn new(machine: MotionAuthority) -> Arc<Self> {
        let view = watch::channel(AuthorityView::of(&machine)).0;
        Arc::new(FakeAuthority {
            machine: Mutex::new(machine),
            view,
        })
    }

    fn on(&self, event: Event) -> Result<(), AuthorityError> {
        let mut machine = self.machine.lock().unwrap();
        let result = machine.on(event, 0).map(|_| ());
        self.view.send_replace(AuthorityView::of(&machine));
        result.map_err(AuthorityError::Refused)
    }

    fn pause(&self, reason: &str) {
        self.on(Event::Pause {
            reason: reason.into(),
            by: "a test".into(),
        })
        .unwrap();
    }

    fn resume(&self) -> Result<(), AuthorityError> {
        self.on(Event::Resume {
            by: "a test".into(),
            protective_clear: Ok(()),
        })
    }

    fn view(&self) -> AuthorityView {
        self.view.borrow().clone()
    }
}

#[async_trait::async_trait]
impl Authority for FakeAuthority {
    fn subscribe(&self) -> watch::Receiver<AuthorityView> {
        self.view.subscribe()
    }

    async fn mission_failed(&self, reason: String) -> Result<(), AuthorityError> {
        self.on(Event::MissionFailed { reason })
    }

    async fn store_failed(&self, error: String) -> Result<(), AuthorityError> {
        self.on(Event::Protective {
            reason: error,
            by: "the mission queue".into(),
            style: bedside_runtime::authority::StopStyle::Controlled,
            contact: None,
        })
    }

    async fn pose_confirmed(&self, by: String) -> Result<(), AuthorityError> {
        self.on(Event::PoseConfirmed { by })
    }
}

fn arrived() -> Result<DriveOutcome, MotionError> {
    Ok(DriveOutcome {
        plans: Vec::new(),
        corrections: 0,
        arrival: None,
    })
}

fn place(x_mm: f64, y_mm: f64) -> PlaceSettings {
    PlaceSettings {
        x_mm,
        y_mm,
        heading_deg: 0.0,
    }
}

fn places() -> Places {
    [
        ("home", place(500.0, 500.0)),
        ("fridge", place(500.0, 2000.0)),
        ("shelf", place(2000.0, 2000.0)),
        ("door", place(2500.0, 500.0)),
        ("bedside", place(2000.0, 500.0)),
    ]
    .into_iter()
    .map(|(name, p)| (name.to_string(), p))
    .collect()
}

fn go_to(place: &str) -> Mission {
    Mission::GoTo {
        target: Target::Place(place.into()),
    }
}

/// The queue and every channel around it.
struct Rig {
    missions: MissionHandle,
    task: JoinHandle<()>,
    calls: mpsc::UnboundedReceiver<Call>,
    authority: Arc<FakeAuthority>,
    _fixes: broadcast::Sender<bedside_runtime::actors::relocaliser::FixEvent>,
    _samples: watch::Sender<Option<bedside_runtime::actors::Sample>>,
}

impl Rig {
    /// Starts the queue on `store`, with the authority restored as the supervisor restores it
    /// (a store with history waits for a person; one on which the robot moved, for the pose).
    fn start(store: MissionStore) -> Rig {
        let stored = store.load().unwrap();
        let restart = Restart {
            history: !stored.records.is_empty() || stored.has_moved,
            moved: stored.has_moved,
        };
        let authority =
            FakeAuthority::new(MotionAuthority::restored(DurableStops::default(), &restart));
        let (samples, samples_rx) = watch::channel(None);
        let (odometer, _) =
            spawn_odometer(Geometry::PAPER, Pose::new(500.0, 500.0, 0.0), samples_rx);
        let (calls_tx, calls) = mpsc::unbounded_channel();
        let drive = Arc::new(FakeDrive {
            calls: calls_tx,
            segments: broadcast::channel(8).0,
        });
        let (fixes, fixes_rx) = broadcast::channel(8);
        let config = QueueConfig {
            places: places(),
            // A 3 × 3 m room around the places, no furniture, the paper's body radius.
            bounds: RoomBounds {
                room: RoomSettings {
                    width_mm: 3000.0,
                    depth_mm: 3000.0,
                    obstacles: Vec::new(),
                },
                body_radius_mm: 380.0,
            },
            routes: Default::default(),
            confirm_by: ConfirmBy::Dwell,
            load_dwell: Duration::from_millis(300),
            home_policy: HomePolicy {
                every_missions: 0,
                after_odometry_mm: 0.0,
            },
        };
        let parts = QueueParts {
            authority: authority.clone(),
            relocaliser: None,
            fixes: fixes_rx,
        };
        let (missions, task) =
            spawn_mission_queue(config, store, stored, drive, odometer, parts).unwrap();
        Rig {
            missions,
            task,
            calls,
            authority,
            _fixes: fixes,
            _samples: samples,
        }
    }

    /// The next call to the motion (within a minute of paused time).
    async fn next_call(&mut self) -> Call {
        tokio::time::timeout(Duration::from_secs(60), self.calls.recv())
            .await
            .expect("the queue called the motion")
            .expect("the fake is alive")
    }

    /// The next drive: its goals and the answer to send.
    async fn next_drive(
        &mut self,
    ) -> (
        Vec<Goal>,
        oneshot::Sender<Result<DriveOutcome, MotionError>>,
    ) {
        match self.next_call().await {
            Call::Drive { goals, reply } => (goals, reply),
            Call::Halt => panic!("expected a drive, got a halt"),
        }
    }

    /// Whether the queue stays off the motion for ten seconds of paused time.
    async fn stays_still(&mut self) -> bool {
        tokio::time::timeout(Duration::from_secs(10), self.calls.recv())
            .await
            .is_err()
    }

    async fn state_of(&self, id: MissionId) -> MissionState {
        self.missions.get(id).await.unwrap().state
    }

    /// Waits until mission `id` is in a state `done` accepts.
    async fn wait_state(
        &self,
        id: MissionId,
        done: impl Fn(&MissionState) -> bool,
    ) -> MissionState {
        for _ in 0..1000 {
            let state = self.state_of(id).await;
            if done(&state) {
                return state;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!(
            "mission {id} never reached the state; it is {:?}",
            self.state_of(id).await
        );
    }

    /// Ends the actor at its next await, as a crash would. Writes it already handed to the
    /// store's blocking pool may still land afterwards: a test that reads the store after a
    /// crash runs the life in [`a_life_that_crashes`], whose runtime's end waits for them.
    async fn crash(self) {
        self.task.abort();
        let _ = self.task.await;
    }
}

/// Runs one life of the runtime to its crash on a runtime of its own (paused clock), and ends
/// that runtime as the process's end would: tokio's blocking pool finishes the store write in
/// progress and drops the ones not started, so nothing from this life reaches the store after
/// this returns. (Aborting the actor alone left a write in flight: CI saw the store's "last
/// alive" time land a millisecond after the crash had been timed.)
fn a_life_that_crashes<T: Send, F: Future<Output = T>>(life: impl FnOnce() -> F + Send) -> T {
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                let runtime = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .start_paused(true)
                    .build()
                    .expect("a runtime for the life");
                let result = runtime.block_on(life());
                drop(runtime);
                result
            })
            .join()
            .expect("the life ran without a panic")
    })
}

fn db(dir: &tempfile::TempDir) -> std::path::PathBuf {
    dir.path().join("missions.db")
}

fn open(path: &Path) -> MissionStore {
    MissionStore::open(path, false).unwrap()
}

/// The goal a drive ends at.
fn end_of(goals: &[Goal]) -> (f64, f64) {
    let last = goals.last().expect("a goal");
    (last.x_mm, last.y_mm)
}

#[tokio::test(start_paused = true)]
async fn a_submitted_mission_drives_and_is_done() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let id = rig.missions.submit(go_to("fridge")).await.unwrap();
    let (goals, reply) = rig.next_drive().await;
    assert_eq!(end_of(&goals), (500.0, 2000.0), "to the fridge");
    assert!(matches!(
        rig.state_of(id).await,
        MissionState::Active { .. }
    ));
    reply.send(arrived()).unwrap();
    rig.wait_state(id, |s| *s == MissionState::Done).await;
    assert_eq!(rig.missions.state(), QueueState::Running);
}

#[tokio::test(start_paused = true)]
async fn an_urgent_mission_runs_before_the_normal_ones_queued_earlier() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let first = rig.missions.submit(go_to("fridge")).await.unwrap();
    let (_, reply) = rig.next_drive().await;
    rig.missions.submit(go_to("shelf")).await.unwrap();
    let urgent = rig
        .missions
        .submit_with(go_to("door"), Priority::Urgent)
        .await
        .unwrap();
    reply.send(arrived()).unwrap();
    rig.wait_state(first, |s| *s == MissionState::Done).await;
    let (goals, _reply) = rig.next_drive().await;
    assert_eq!(end_of(&goals), (2500.0, 500.0), "the door (urgent) first");
    assert!(matches!(
        rig.state_of(urgent.id).await,
        MissionState::Active { .. }
    ));
}

#[tokio::test(start_paused = true)]
async fn cancelling_the_active_mission_stops_the_robot() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let id = rig.missions.submit(go_to("fridge")).await.unwrap();
    let (_, reply) = rig.next_drive().await;
    let record = rig.missions.cancel(id).await.unwrap();
    assert_eq!(record.state, MissionState::Cancelled);
    assert!(matches!(rig.next_call().await, Call::Halt), "halted");
    assert!(
        reply.is_closed(),
        "the drive itself was dropped (its plan abandoned)"
    );
}

#[tokio::test(start_paused = true)]
async fn a_paused_queue_starts_nothing_until_resumed() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    rig.authority.pause("patient asleep");
    let id = rig.missions.submit(go_to("fridge")).await.unwrap();
    assert!(rig.stays_still().await, "nothing moves while paused");
    assert_eq!(rig.state_of(id).await, MissionState::Queued);
    assert!(
        matches!(rig.missions.state(), QueueState::Paused { reason } if reason.contains("patient asleep"))
    );
    rig.authority.resume().unwrap();
    rig.next_drive().await;
    assert_eq!(rig.missions.state(), QueueState::Running);
}

/// A drive that fails for itself (not a stop) fails the mission and pauses the missions
/// through the authority, until a person resumes.
#[tokio::test(start_paused = true)]
async fn a_failed_drive_fails_the_mission_and_pauses_the_queue() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let first = rig.missions.submit(go_to("fridge")).await.unwrap();
    let second = rig.missions.submit(go_to("shelf")).await.unwrap();
    let (_, reply) = rig.next_drive().await;
    let timeout = MotionError::SegmentTimeout {
        index: 1,
        limit_ms: 9000,
    };
    reply.send(Err(timeout)).unwrap();
    let state = rig
        .wait_state(first, |s| matches!(s, MissionState::Failed { .. }))
        .await;
    assert!(format!("{state:?}").contains("9000 ms"), "{state:?}");
    let QueueState::Paused { reason } = rig.missions.state() else {
        panic!("paused after a failure");
    };
    assert!(reason.contains("mission #1 failed"), "{reason}");
    assert!(
        rig.authority.view().pause.is_some(),
        "a pause, kept across a restart"
    );
    assert!(rig.stays_still().await, "the next mission waits");
    assert_eq!(rig.state_of(second).await, MissionState::Queued);
    rig.authority.resume().unwrap();
    let (goals, _) = rig.next_drive().await;
    assert_eq!(end_of(&goals), (2000.0, 2000.0));
}

/// Issue 25 items 2, 5 and 10: a stop under a drive (a pause, an e-stop, a fault, a take-over)
/// holds the mission — queued again at the head of the queue, before an urgent one, at the step
/// it was at — and after a resume it goes on from that step, re-planned from where the robot is.
#[tokio::test(start_paused = true)]
async fn a_stop_holds_the_mission_at_its_step_and_a_resume_goes_on_from_there() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let fetch = Mission::Fetch {
        item: "water".into(),
        from: "fridge".into(),
        to: Some("bedside".into()),
    };
    let id = rig.missions.submit(fetch).await.unwrap();
    let (goals, reply) = rig.next_drive().await;
    assert_eq!(end_of(&goals), (500.0, 2000.0), "to the fridge");
    reply.send(arrived()).unwrap();
    // Loaded (the dwell), then the drive to the bedside, stopped under way.
    let (goals, reply) = rig.next_drive().await;
    assert_eq!(end_of(&goals), (2000.0, 500.0), "to the bedside");
    rig.authority.pause("patient asleep");
    reply
        .send(Err(MotionError::Revoked("paused: patient asleep".into())))
        .unwrap();
    let urgent = rig
        .missions
        .submit_with(go_to("door"), Priority::Urgent)
        .await
        .unwrap();
    let held = rig.missions.get(id).await.unwrap();
    let held = match held.held {
        Some(h) => h,
        None => {
            rig.wait_state(id, |s| *s == MissionState::Queued).await;
            rig.missions.get(id).await.unwrap().held.expect("held")
        }
    };
    assert_eq!(held.step, 2, "held at the drive to the bedside");
    assert!(held.reason.contains("patient asleep"), "{}", held.reason);
    assert!(rig.stays_still().await, "nothing moves while paused");
    rig.authority.resume().unwrap();
    let (goals, reply) = rig.next_drive().await;
    assert_eq!(
        end_of(&goals),
        (2000.0, 500.0),
        "the same mission goes on to the bedside, before the urgent one"
    );
    assert!(matches!(
        rig.state_of(id).await,
        MissionState::Active { step: 2, .. }
    ));
    reply.send(arrived()).unwrap();
    rig.wait_state(id, |s| *s == MissionState::Done).await;
    assert_eq!(
        rig.state_of(urgent.id).await,
        MissionState::Active {
            step: 0,
            description: "drive to door (2500.0 mm, 500.0 mm, 0.00°)".into()
        }
    );
}

/// A fault under a drive is a stop too: held, not failed.
#[tokio::test(start_paused = true)]
async fn a_fault_under_a_drive_holds_the_mission() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let id = rig.missions.submit(go_to("fridge")).await.unwrap();
    let (_, reply) = rig.next_drive().await;
    rig.authority
        .on(Event::Protective {
            reason: "bumper closed".into(),
            by: "the watchdog".into(),
            style: bedside_runtime::authority::StopStyle::Now,
            contact: None,
        })
        .unwrap();
    let stale = Fault::StaleSamples {
        age_ms: 260,
        blind_mm: 52.0,
        bound_mm: 50.0,
    };
    reply.send(Err(MotionError::Fault(stale))).unwrap();
    rig.wait_state(id, |s| *s == MissionState::Queued).await;
    let record = rig.missions.get(id).await.unwrap();
    assert!(record.held.unwrap().reason.contains("260 ms"));
    assert!(rig.stays_still().await);
}

/// Runs mission 1 on a file database, so the robot has moved on it, and crashes mid-drive.
fn moved_then_crashed(path: &Path) -> MissionId {
    a_life_that_crashes(|| async {
        let mut rig = Rig::start(open(path));
        let id = rig.missions.submit(go_to("fridge")).await.unwrap();
        let _drive = rig.next_drive().await;
        rig.crash().await;
        id
    })
}

/// Issue 25 item 4: after a restart nothing moves — not when the pose is confirmed, only when a
/// person then resumes.
#[tokio::test(start_paused = true)]
async fn after_a_restart_a_confirmed_pose_starts_nothing_until_a_resume() {
    let dir = tempfile::tempdir().unwrap();
    let interrupted = moved_then_crashed(&db(&dir));
    let mut rig = Rig::start(open(&db(&dir)));
    assert!(rig.missions.restored().moved);
    assert!(matches!(
        rig.state_of(interrupted).await,
        MissionState::Interrupted { .. }
    ));
    rig.missions.submit(go_to("shelf")).await.unwrap();
    assert!(
        rig.stays_still().await,
        "nothing moves with the position unknown"
    );
    assert!(
        rig.authority.resume().is_err(),
        "a resume is refused while the position is unknown"
    );
    rig.missions
        .confirm_pose(Some(Pose::new(500.0, 500.0, 0.0)), "a test")
        .await
        .unwrap();
    assert!(rig.stays_still().await, "the confirmation starts nothing");
    rig.authority.resume().unwrap();
    rig.next_drive().await;
}

/// The missions wait while the robot is lost: the drive under way is held (the motion stage
/// revokes it), a fix trusts the pose again but starts nothing, and a resume goes on.
#[tokio::test(start_paused = true)]
async fn a_lost_robot_holds_the_active_mission_until_found_and_resumed() {
    let mut rig = Rig::start(MissionStore::in_memory().unwrap());
    let id = rig.missions.submit(go_to("fridge")).await.unwrap();
    let (_, reply) = rig.next_drive().await;
    rig.authority
        .on(Event::FixFailed {
            reason: "ranges disagree".into(),
        })
        .unwrap();
    reply
        .send(Err(MotionError::Revoked("lost: ranges disagree".into())))
        .unwrap();
    rig.wait_state(id, |s| *s == MissionState::Queued).await;
    rig.authority.on(Event::FixSucceeded).unwrap();
    assert!(rig.stays_still().await, "found, but waiting for a person");
    rig.authority.resume().unwrap();
    rig.next_drive().await;
}

/// Issue 14 item 10: a retried submission with the same key is the first mission, also after a
/// crash; the same key with another mission is refused.
#[tokio::test(start_paused = true)]
async fn a_retried_submission_with_the_same_key_is_one_mission() {
    let dir = tempfile::tempdir().unwrap();
    let key = Some("retry-7".to_string());
    let first = a_life_that_crashes(|| async {
        let rig = Rig::start(open(&db(&dir)));
        rig.authority.pause("hold");
        let submit = || {
            rig.missions
                .submit_idempotent(go_to("fridge"), Priority::Normal, key.clone())
        };
        let Submitted::New(first) = submit().await.unwrap() else {
            panic!("the first submission is new");
        };
        assert_eq!(submit().await.unwrap(), Submitted::Replayed(first.clone()));
        let other = rig
            .missions
            .submit_idempotent(go_to("shelf"), Priority::Normal, key.clone())
            .await
            .unwrap();
        assert_eq!(other, Submitted::KeyReused(first.clone()));
        rig.crash().await;
        first
    });
    let rig = Rig::start(open(&db(&dir)));
    let again = rig
        .missions
        .submit_idempotent(go_to("fridge"), Priority::Normal, key.clone())
        .await
        .unwrap();
    assert_eq!(again, Submitted::Replayed(first));
    assert_eq!(rig.missions.list().await.unwrap().len(), 1, "one mission");
}

/// Issue 14 item 11: an interrupted mission ends when the runtime was last known alive, not at
/// the restart.
#[tokio::test(start_paused = true)]
async fn an_interrupted_mission_ends_when_the_runtime_was_last_alive() {
    let dir = tempfile::tempdir().unwrap();
    let id = moved_then_crashed(&db(&dir));
    let crashed_ms = bedside_mission::book::now_ms();
    // Wall-clock time passes between the crash and the restart (the records use it).
    std::thread::sleep(Duration::from_millis(30));
    let restart_ms = bedside_mission::book::now_ms();
    let rig = Rig::start(open(&db(&dir)));
    let record = rig.missions.get(id).await.unwrap();
    let finished = record
        .finished_ms
        .expect("known: the store had the alive time");
    assert!(
        finished <= crashed_ms && finished < restart_ms,
        "finished {finished}, crashed by {crashed_ms}, restarted at {restart_ms}"
    );
    assert!(finished >= record.started_ms.unwrap());
}
