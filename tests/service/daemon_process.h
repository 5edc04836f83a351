// A real `ccbetad` process (or any other program) for tests: started with
// fork/exec, stopped with SIGTERM or killed with SIGKILL, restarted on the
// same database; its output optionally captured in a file.

#ifndef CCBETA_TESTS_SERVICE_DAEMON_PROCESS_H_
#define CCBETA_TESTS_SERVICE_DAEMON_PROCESS_H_

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "absl/time/clock.h"
#include "client/client.h"

namespace ccbeta::testing {

// Resident memory (VmRSS) of `pid`, in MiB; -1 if it cannot be read.
inline double ResidentMiB(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return -1;
}

// Tests that read a process's resident memory: under AddressSanitizer, freed
// memory sits in a quarantine of up to 256 MiB that looks like growth. This
// shrinks it for the processes started from now on (ASAN_OPTIONS is
// inherited); it does nothing in other builds.
inline void ShrinkAsanQuarantine() {
#if defined(__SANITIZE_ADDRESS__)
  constexpr bool kAsan = true;
#elif defined(__has_feature)
  constexpr bool kAsan = __has_feature(address_sanitizer);
#else
  constexpr bool kAsan = false;
#endif
  if (!kAsan) return;
  const char* old = std::getenv("ASAN_OPTIONS");
  std::string options = old != nullptr ? old : "";
  if (!options.empty()) options += ":";
  options += "quarantine_size_mb=1:thread_local_quarantine_size_kb=64";
  setenv("ASAN_OPTIONS", options.c_str(), 1);
}

class DaemonProcess {
 public:
  DaemonProcess(std::string binary, std::vector<std::string> args)
      : binary_(std::move(binary)), args_(std::move(args)) {}
  ~DaemonProcess() {
    if (pid_ > 0) Kill();
  }

  // Standard output and error go to `path` (appended) from the next Start.
  void set_output(std::string path) { output_ = std::move(path); }

  // Starts the process; returns false if it could not be started.
  bool Start() {
    pid_ = fork();
    if (pid_ < 0) return false;
    if (pid_ == 0) {
      if (!output_.empty()) {
        const int fd = open(output_.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
        if (fd < 0) _exit(126);
        dup2(fd, 1);
        dup2(fd, 2);
        close(fd);
      }
      std::vector<char*> argv;
      argv.push_back(const_cast<char*>(binary_.c_str()));
      for (std::string& a : args_) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(binary_.c_str(), argv.data());
      _exit(127);
    }
    return true;
  }

  // Polls `target` with ListTables until it answers, at most `timeout`;
  // `options` for TLS and a token.
  bool WaitServing(const std::string& target, absl::Duration timeout,
                   Client::Options options = Client::Options()) {
    options.timeout = absl::Milliseconds(200);
    const absl::Time end = absl::Now() + timeout;
    while (absl::Now() < end) {
      // A new channel each time: a channel that failed to connect waits out
      // its reconnect backoff before trying again.
      if (Client::Connect(target, options)->ListTables().ok()) return true;
      if (Exited()) return false;
      absl::SleepFor(absl::Milliseconds(10));
    }
    return false;
  }

  // SIGKILL and reap: the crash.
  void Kill() {
    kill(pid_, SIGKILL);
    Wait();
  }

  void Signal(int signal) { kill(pid_, signal); }
  pid_t pid() const { return pid_; }  // -1 when not running

  // SIGTERM; returns the exit code (minus the signal's number if killed by one).
  int Stop() {
    kill(pid_, SIGTERM);
    return Wait();
  }

  // Waits for the process and returns its exit code (minus the signal's
  // number if a signal ended it).
  int Wait() {
    int status = 0;
    while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
    }
    pid_ = -1;
    return WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
  }

  // The exit code `Exited` saw (as `Wait` returns it).
  int last_exit_code() const { return exit_code_; }

  bool Exited() {
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
      pid_ = -1;
      return true;
    }
    return false;
  }

 private:
  std::string binary_;
  std::vector<std::string> args_;
  std::string output_;
  pid_t pid_ = -1;
  int exit_code_ = 0;
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SERVICE_DAEMON_PROCESS_H_
