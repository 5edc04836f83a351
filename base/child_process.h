// A child process for tests and benchmarks that run real programs (ccbetad,
// the fake robot, the bridge): started with fork/exec, stopped with SIGTERM
// or killed with SIGKILL, restarted with the same arguments; its output
// optionally captured in a file. Not thread-safe.
//
// Started from a process's main thread, the child is killed when that
// process dies (PR_SET_PDEATHSIG), however it dies: a test that aborts
// leaves no ccbetad behind holding its output pipe open (ctest then waited
// out its whole timeout). From another thread it is not, since the signal
// comes when the thread that forked exits, not the process.
//
//   ChildProcess daemon("build/server/ccbetad", {"--listen=unix:s", "--db=d"});
//   daemon.set_output("ccbetad.log");
//   if (!daemon.Start()) ...;
//   ...
//   int code = daemon.Stop();  // SIGTERM, then its exit code

#ifndef CCBETA_BASE_CHILD_PROCESS_H_
#define CCBETA_BASE_CHILD_PROCESS_H_

#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/syscall.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <string>
#include <utility>
#include <vector>

namespace ccbeta {

// Resident memory (VmRSS) of `pid`, in MiB; -1 if it cannot be read.
inline double ResidentMiB(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return -1;
}

class ChildProcess {
 public:
  ChildProcess(std::string binary, std::vector<std::string> args)
      : binary_(std::move(binary)), args_(std::move(args)) {}
  virtual ~ChildProcess() {
    if (pid_ > 0) Kill();
  }

  // Standard output and error go to `path` (appended) from the next Start.
  void set_output(std::string path) { output_ = std::move(path); }

  // Starts the process; returns false if it could not be started.
  bool Start() {
    const pid_t parent = getpid();
    const bool main_thread = static_cast<pid_t>(syscall(SYS_gettid)) == parent;
    pid_ = fork();
    if (pid_ < 0) return false;
    if (pid_ == 0) {
      if (main_thread) {
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        if (getppid() != parent) _exit(125);  // the parent died before prctl
      }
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

  // Each of these does nothing to a process that is not running (never
  // started, or already reaped): kill(-1, ...) would signal every process
  // this user may signal, and waitpid(-1, ...) reap any child.

  // SIGKILL and reap: the crash.
  void Kill() {
    if (pid_ <= 0) return;
    kill(pid_, SIGKILL);
    Wait();
  }

  void Signal(int signal) {
    if (pid_ > 0) kill(pid_, signal);
  }
  pid_t pid() const { return pid_; }  // -1 when not running

  // SIGTERM; returns the exit code (minus the signal's number if killed by
  // one), or the one Exited saw if it had ended already.
  int Stop() {
    if (pid_ <= 0) return exit_code_;
    kill(pid_, SIGTERM);
    return Wait();
  }

  // Waits for the process and returns its exit code (minus the signal's
  // number if a signal ended it), or the one Exited saw.
  int Wait() {
    if (pid_ <= 0) return exit_code_;
    int status = 0;
    while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
    }
    pid_ = -1;
    exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
    return exit_code_;
  }

  // The exit code `Exited` or `Wait` saw last.
  int last_exit_code() const { return exit_code_; }

  bool Exited() {
    if (pid_ <= 0) return true;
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

}  // namespace ccbeta

#endif  // CCBETA_BASE_CHILD_PROCESS_H_
