#include "bench/shutdown.h"

#include <signal.h>

#include <algorithm>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "base/child_process.h"
#include "bench/workload.h"
#include "client/client.h"

namespace ccbeta::bench {

std::vector<ShutdownTimes> MeasureShutdown(const std::string& binary, const std::string& dir,
                                           int starts) {
  const std::vector<std::pair<std::string, std::vector<std::string>>> configs = {
      {"plain", {}},
      {"http", {"--http_listen=127.0.0.1:0"}},
      {"http+metrics", {"--http_listen=127.0.0.1:0", "--metrics_listen=127.0.0.1:0"}},
  };
  std::vector<ShutdownTimes> results;
  for (const auto& [name, flags] : configs) {
    ShutdownTimes t;
    t.config = name;
    for (int i = 0; i < starts && t.error.empty(); ++i) {
      const std::string db = absl::StrCat(dir, "/shutdown-", name, "-", i, ".db");
      const std::string target = absl::StrCat("unix:", dir, "/shutdown.sock");
      std::vector<std::string> args = {"--listen=" + target, "--db=" + db};
      args.insert(args.end(), flags.begin(), flags.end());
      ChildProcess daemon(binary, args);
      daemon.set_output(dir + "/shutdown.log");
      if (!daemon.Start() ||
          !WaitUntilServing(target, absl::Seconds(30), {}, [&] { return daemon.Exited(); }).ok()) {
        t.error = absl::StrCat("ccbetad ", name, " did not start (", dir, "/shutdown.log)");
        break;
      }
      const Clock::time_point t0 = Clock::now();
      daemon.Signal(SIGTERM);
      const int code = daemon.Wait();
      t.ms.push_back(SecondsSince(t0) * 1e3);
      if (code != 0) t.error = absl::StrCat("ccbetad ", name, " exited ", code, " on SIGTERM");
      std::filesystem::remove(db);
    }
    std::sort(t.ms.begin(), t.ms.end());
    results.push_back(std::move(t));
  }
  return results;
}

}  // namespace ccbeta::bench
