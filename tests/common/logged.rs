//! Devices that log what they are given and see, with the tokio instant, beside the log lines
//! that matter: what a test checks the order of.

/// Records every motor command and every bumper change with the tokio instant it happened at.
#[derive(Clone, Default)]
pub struct Log(std::sync::Arc<std::sync::Mutex<Vec<(tokio::time::Instant, Entry)>>>);

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Entry {
    Command {
        stop: bool,
    },
    BumperClosed,
    /// The watchdog's "fault latched" log line.
    LatchLogged,
}

pub struct LoggedMotors(pub Box<dyn bedside_runtime::hal::WheelMotors>, pub Log);
pub struct LoggedBumpers(pub Box<dyn bedside_runtime::hal::Bumpers>, pub Log);

impl bedside_runtime::hal::WheelMotors for LoggedMotors {
    fn command(
        &mut self,
        command: bedside_runtime::wheels::WheelPair<bedside_runtime::hal::DriveCommand>,
    ) -> bedside_runtime::hal::HalFuture<'_, ()> {
        self.1.push(Entry::Command {
            stop: command.left.is_stop() && command.right.is_stop(),
        });
        self.0.command(command)
    }
}

#[async_trait::async_trait]
impl bedside_runtime::hal::Bumpers for LoggedBumpers {
    async fn state(
        &mut self,
    ) -> bedside_runtime::hal::HalResult<bedside_runtime::hal::BumperState> {
        self.0.state().await
    }

    async fn next_change(
        &mut self,
    ) -> bedside_runtime::hal::HalResult<bedside_runtime::hal::BumperState> {
        let state = self.0.next_change().await?;
        if state.any_closed() {
            self.1.push(Entry::BumperClosed);
        }
        Ok(state)
    }
}

/// Puts the watchdog's "fault latched" log line in the log, in order with the commands.
pub struct LatchLines(pub Log);

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for LatchLines {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        struct Message(bool);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                if field.name() == "message" && format!("{value:?}").contains("fault latched") {
                    self.0 = true;
                }
            }
        }
        let mut message = Message(false);
        event.record(&mut message);
        if message.0 {
            self.0.push(Entry::LatchLogged);
        }
    }
}

impl Log {
    pub fn push(&self, entry: Entry) {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((tokio::time::Instant::now(), entry));
    }

    pub fn entries(&self) -> Vec<(tokio::time::Instant, Entry)> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// An empty 6 × 3 m room with a chair 1.7 m ahead of the robot: a drive to the far wall closes
/// the bumper on it.
pub fn chair_ahead() -> bedside::BedsideSettings {
    let mut config = super::empty_room(6000.0, 3000.0, super::place(800.0, 1500.0, 0.0));
    config.sim.as_mut().expect("the simulator").boxes = vec![bedside_sim::BoxSettings {
        name: "chair".into(),
        x_min_mm: 2500.0,
        y_min_mm: 1200.0,
        x_max_mm: 2900.0,
        y_max_mm: 1800.0,
    }];
    config
}

/// Starts the robot on `config` with its motors and bumpers logging into `log`.
pub async fn start_logged(config: &bedside::BedsideSettings, log: &Log) -> bedside::Robot {
    let mut opened = bedside::open(config).expect("the simulator opens");
    opened.devices.motors = Box::new(LoggedMotors(opened.devices.motors, log.clone()));
    opened.devices.bumpers = Box::new(LoggedBumpers(opened.devices.bumpers, log.clone()));
    bedside::Robot::start(config, opened.devices)
        .await
        .expect("robot starts")
}

/// Sends the robot to the far wall of [`chair_ahead`]'s room and waits until the bumper's stop on
/// the chair holds the mission.
pub async fn drive_into_the_chair(robot: &bedside::Robot) {
    let id = robot
        .missions
        .submit(super::go_to(super::place(5000.0, 1500.0, 0.0)))
        .await
        .unwrap();
    super::wait_held(robot, id).await;
}
