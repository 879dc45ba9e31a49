//! Health (MAVLINK.md "Degraded operation"): finding the autopilot by its HEARTBEAT, noticing it go silent, come
//! back and reboot (time_boot_ms going backwards), and redoing the start-up each time.

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavSeverity, MavType, HEARTBEAT_DATA};

use super::encode::Autopilot;
use super::{Companion, Level, US};

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct AutopilotLink {
    pub(super) system_id: u8,
    pub(super) component_id: u8,
    pub(super) kind: Autopilot,
    pub(super) last_heartbeat_us: u64,
    pub(super) last_boot_ms: Option<u32>,
    pub(super) lost: bool,
}

impl Companion {
    pub(super) fn is_autopilot(&self, from: (u8, u8)) -> bool {
        self.autopilot.is_some_and(|a| (a.system_id, a.component_id) == from)
    }

    pub(super) fn on_heartbeat(&mut self, t_us: u64, from: (u8, u8), h: &HEARTBEAT_DATA) {
        let kind = match h.autopilot {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Autopilot::ArduPilot,
            MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
            _ => return, // a GCS, a camera, ourselves: not an autopilot
        };
        if matches!(h.mavtype, MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER) {
            return;
        }
        match &mut self.autopilot {
            Some(a) if (a.system_id, a.component_id) == from => {
                a.last_heartbeat_us = t_us;
                if a.lost {
                    a.lost = false;
                    self.stats.autopilot_regained += 1;
                    self.event(t_us, Level::Info, "autopilot link regained: redoing start-up".into());
                    self.start_up(t_us);
                }
            }
            Some(_) => {} // another autopilot on the same link: stay with the first
            None => {
                self.autopilot = Some(AutopilotLink {
                    system_id: from.0,
                    component_id: from.1,
                    kind,
                    last_heartbeat_us: t_us,
                    last_boot_ms: None,
                    lost: false,
                });
                let name = match kind {
                    Autopilot::ArduPilot => "ArduPilot",
                    Autopilot::Px4 => "PX4",
                };
                self.event(
                    t_us,
                    Level::Info,
                    format!("autopilot found: {name}, system {} component {}", from.0, from.1),
                );
                self.autopilot_found_us.get_or_insert(t_us);
                self.start_up(t_us);
                if !self.started {
                    self.started = true;
                    self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Hippo3D started");
                }
            }
        }
    }

    pub(super) fn on_boot_time(&mut self, t_us: u64, from: (u8, u8), time_boot_ms: u32) {
        let Some(a) = self.autopilot.as_mut().filter(|a| (a.system_id, a.component_id) == from) else {
            return;
        };
        let rebooted = a.last_boot_ms.is_some_and(|prev| time_boot_ms.saturating_add(1000) < prev);
        a.last_boot_ms = Some(time_boot_ms);
        if rebooted {
            self.stats.autopilot_reboots += 1;
            self.event(t_us, Level::Warning, "autopilot rebooted: redoing start-up, resetting its position".into());
            self.reset_wanted = true; // the EKF restarted: let it take our position at once
            self.start_up(t_us);
        }
    }

    /// Notices the autopilot going silent; while it is heard, keeps the commands going.
    pub(super) fn watch_autopilot(&mut self, t_us: u64) {
        if let Some(a) = self.autopilot.filter(|a| !a.lost) {
            if t_us.saturating_sub(a.last_heartbeat_us) as f64 / US > self.params.autopilot_timeout_s {
                self.autopilot.as_mut().expect("checked").lost = true;
                self.stats.autopilot_lost += 1;
                self.queue.clear();
                self.in_flight = None;
                self.event(t_us, Level::Warning, "autopilot silent: link lost (SLAM and logging continue)".into());
            } else {
                self.keep_commands(t_us);
            }
        }
    }
}
