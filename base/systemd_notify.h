// Telling systemd how a service is doing (sd_notify(3)), for the programs
// that run as services (ccbetad, ccbeta-bridge). Each call does nothing when
// the program was not started by systemd with Type=notify (no
// NOTIFY_SOCKET), so the programs run the same by hand.

#ifndef CCBETA_BASE_SYSTEMD_NOTIFY_H_
#define CCBETA_BASE_SYSTEMD_NOTIFY_H_

#include <string>

#include "absl/time/time.h"

namespace ccbeta::systemd {

// READY=1, with a one-line status for `systemctl status`.
void NotifyReady(const std::string& status);
void NotifyStatus(const std::string& status);
void NotifyStopping();
// The interval systemd expects WATCHDOG=1 within (WatchdogSec=), or zero
// when it watches nothing.
absl::Duration WatchdogInterval();
void NotifyWatchdog();

}  // namespace ccbeta::systemd

#endif  // CCBETA_BASE_SYSTEMD_NOTIFY_H_
