//! Start-up and commands (MAVLINK.md "Start-up"): the companion's HEARTBEAT, the message rates requested with
//! MAV_CMD_SET_MESSAGE_INTERVAL (one command in flight at a time, retried, re-asserted), and the global origin
//! (requested, then set by command, then by message). Pure: messages out, the clock as data.

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_INT_DATA,
    COMMAND_LONG_DATA, HEARTBEAT_DATA,
};

use super::{us, Companion, Level};

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Command {
    SetInterval { message_id: u32, interval_us: f32 },
    RequestOrigin,
    SetOrigin,
}

impl Command {
    fn id(&self) -> MavCmd {
        match self {
            Command::SetInterval { .. } => MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            Command::RequestOrigin => MavCmd::MAV_CMD_REQUEST_MESSAGE,
            Command::SetOrigin => MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct InFlight {
    command: Command,
    sent_us: u64,
    attempts: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum OriginState {
    /// Not asked for, or done.
    Idle,
    /// Waiting for GPS_GLOBAL_ORIGIN after requesting it, until this time.
    Requested { until_us: u64 },
    /// Setting it.
    Setting,
    /// The autopilot has an origin.
    Known,
}

impl Companion {
    /// Sends the own HEARTBEAT when it is due.
    pub(super) fn heartbeat_due(&mut self, t_us: u64) {
        if t_us >= self.next_heartbeat_us {
            self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
            self.next_heartbeat_us = t_us + us(self.params.heartbeat_period_s);
        }
    }

    /// While the autopilot is heard: re-asserts the rates when due, gives up waiting for an origin that never
    /// came, and resends or advances the commands.
    pub(super) fn keep_commands(&mut self, t_us: u64) {
        if t_us >= self.next_reassert_us && !self.options.passive {
            self.queue_intervals();
            self.next_reassert_us = t_us + us(self.params.interval_reassert_s);
        }
        if let OriginState::Requested { until_us } = self.origin {
            if t_us >= until_us {
                self.set_origin(t_us); // accepted but no GPS_GLOBAL_ORIGIN came: none is set
            }
        }
        self.pump_commands(t_us);
    }

    /// Start-up steps 3–5: rates, then the origin (when given); TIMESYNC is answered throughout.
    pub(super) fn start_up(&mut self, t_us: u64) {
        self.queue.clear();
        self.in_flight = None;
        if self.options.passive {
            return;
        }
        self.queue_intervals();
        self.next_reassert_us = t_us + us(self.params.interval_reassert_s);
        if self.options.origin.is_some() {
            self.origin = OriginState::Idle;
            self.queue.push_back(Command::RequestOrigin);
        }
        self.pump_commands(t_us);
    }

    pub(super) fn queue_intervals(&mut self) {
        for (message_id, hz) in [
            (30, self.params.attitude_rate_hz),
            (self.fuser.depth_message_id(), self.params.pressure_rate_hz),
            (132, self.params.distance_sensor_rate_hz),
        ] {
            let command = Command::SetInterval { message_id, interval_us: (1e6 / hz) as f32 };
            if !self.queue.contains(&command) && self.in_flight.map(|f| f.command) != Some(command) {
                self.queue.push_back(command);
            }
        }
    }

    pub(super) fn on_ack(&mut self, t_us: u64, command: MavCmd, result: MavResult) {
        let Some(flight) = self.in_flight.filter(|f| f.command.id() == command) else {
            return;
        };
        self.in_flight = None;
        let accepted = result == MavResult::MAV_RESULT_ACCEPTED;
        match flight.command {
            Command::SetInterval { message_id, interval_us } => {
                if accepted {
                    self.stats.intervals_accepted += 1;
                } else {
                    self.stats.intervals_refused += 1;
                    self.event(
                        t_us,
                        Level::Warning,
                        format!("the autopilot refused message {message_id} every {interval_us:.0} µs: {result:?}"),
                    );
                }
            }
            Command::RequestOrigin => {
                if accepted && self.origin != OriginState::Known {
                    self.origin = OriginState::Requested { until_us: t_us + us(2.0) };
                } else if !accepted {
                    self.set_origin(t_us);
                }
            }
            Command::SetOrigin => match result {
                MavResult::MAV_RESULT_ACCEPTED => {
                    self.stats.origin_sets += 1;
                    self.origin = OriginState::Known;
                    self.event(t_us, Level::Info, "global origin set".into());
                }
                MavResult::MAV_RESULT_DENIED => {
                    // ArduPilot refuses once the origin is set this boot.
                    self.origin = OriginState::Known;
                    self.event(t_us, Level::Info, "global origin already set on the autopilot".into());
                }
                _ => self.set_origin_by_message(t_us),
            },
        }
        self.pump_commands(t_us);
    }

    fn set_origin(&mut self, _t_us: u64) {
        if self.origin != OriginState::Known {
            self.origin = OriginState::Setting;
            self.queue.push_front(Command::SetOrigin);
        }
    }

    #[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN is deprecated in favour of the command, which some firmware lacks
    fn set_origin_by_message(&mut self, t_us: u64) {
        let Some(o) = self.options.origin else { return };
        let (target_system, _) = self.target();
        self.send(MavMessage::SET_GPS_GLOBAL_ORIGIN(mavlink::dialects::ardupilotmega::SET_GPS_GLOBAL_ORIGIN_DATA {
            latitude: (o.latitude_deg * 1e7).round() as i32,
            longitude: (o.longitude_deg * 1e7).round() as i32,
            altitude: (o.altitude_m * 1000.0).round() as i32,
            target_system,
            time_usec: t_us,
        }));
        self.stats.origin_sets += 1;
        self.origin = OriginState::Known;
        self.event(
            t_us,
            Level::Info,
            "global origin sent with SET_GPS_GLOBAL_ORIGIN (the command is unsupported)".into(),
        );
    }

    /// Sends the next queued command when none is in flight; resends or gives up a command without an ACK.
    fn pump_commands(&mut self, t_us: u64) {
        if let Some(f) = self.in_flight {
            if t_us < f.sent_us + us(self.params.command_timeout_s) {
                return;
            }
            if f.attempts < self.params.command_attempts {
                self.in_flight = Some(InFlight { sent_us: t_us, attempts: f.attempts + 1, ..f });
                self.send_command(f.command, f.attempts);
                return;
            }
            self.in_flight = None;
            self.stats.commands_unacknowledged += 1;
            self.event(t_us, Level::Warning, format!("no COMMAND_ACK for {:?}", f.command));
            match f.command {
                Command::RequestOrigin => self.set_origin(t_us),
                Command::SetOrigin => self.set_origin_by_message(t_us),
                Command::SetInterval { .. } => {}
            }
        }
        if let Some(command) = self.queue.pop_front() {
            self.in_flight = Some(InFlight { command, sent_us: t_us, attempts: 1 });
            self.send_command(command, 0);
        }
    }

    fn send_command(&mut self, command: Command, confirmation: u32) {
        let (target_system, target_component) = self.target();
        let long = |command, param1, param2| {
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1,
                param2,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command,
                target_system,
                target_component,
                confirmation: confirmation.min(255) as u8,
            })
        };
        let message = match command {
            Command::SetInterval { message_id, interval_us } => {
                long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, message_id as f32, interval_us)
            }
            Command::RequestOrigin => long(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0),
            Command::SetOrigin => {
                let Some(o) = self.options.origin else { return };
                MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                    param1: 0.0,
                    param2: 0.0,
                    param3: 0.0,
                    param4: 0.0,
                    x: (o.latitude_deg * 1e7).round() as i32,
                    y: (o.longitude_deg * 1e7).round() as i32,
                    z: o.altitude_m as f32,
                    command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
                    target_system,
                    target_component,
                    frame: MavFrame::MAV_FRAME_GLOBAL,
                    current: 0,
                    autocontinue: 0,
                })
            }
        };
        self.send(message);
    }
}
