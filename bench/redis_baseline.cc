#include "bench/redis_baseline.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_format.h"
#include "absl/types/span.h"
#include "core/estimator_table.h"
#include "core/step_size_rule.h"

namespace ccbeta::bench {
namespace {

struct RedisReplyFree {
  void operator()(redisReply* r) const { freeReplyObject(r); }
};
using Reply = std::unique_ptr<redisReply, RedisReplyFree>;
// The argv of one EVALSHA applying `n` pairs.
struct Call {
  std::vector<std::string> args;
  std::vector<const char*> argv;
  std::vector<size_t> lens;
  void Build(const std::string& sha, const std::string& table, KeyGen& keys, int n) {
    args = {"EVALSHA", sha, "1", table};
    for (int i = 0; i < n; ++i) {
      args.push_back(std::to_string(keys.Next()));
      args.push_back(absl::StrFormat("%.17g", keys.Value()));
    }
    argv.clear();
    lens.clear();
    for (const std::string& a : args) {
      argv.push_back(a.data());
      lens.push_back(a.size());
    }
  }
};

}  // namespace

Redis ConnectRedis(const std::string& address) {
  Redis r;
  if (address.rfind("unix:", 0) == 0) {
    r.reset(redisConnectUnix(address.substr(5).c_str()));
  } else {
    const size_t colon = address.rfind(':');
    if (colon == std::string::npos) return nullptr;
    int port = 0;
    if (!absl::SimpleAtoi(address.substr(colon + 1), &port)) return nullptr;
    r.reset(redisConnect(address.substr(0, colon).c_str(), port));
  }
  if (r == nullptr || r->err) return nullptr;
  return r;
}

std::string LoadScript(redisContext* r, const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  Reply reply(static_cast<redisReply*>(redisCommand(r, "SCRIPT LOAD %s", text.str().c_str())));
  if (!reply || reply->type != REDIS_REPLY_STRING) return "";
  return std::string(reply->str, reply->len);
}

LatencyHistogram RedisRoundTrips(redisContext* r, const std::string& sha, const Workload& w,
                                 int count) {
  LatencyHistogram h;
  KeyGen keys(w, 7);
  Call call;
  const std::string hash = "bench:rt:" + w.name;
  for (int i = -count / 10; i < count; ++i) {
    call.Build(sha, hash, keys, 1);
    const Clock::time_point t0 = Clock::now();
    Reply reply(static_cast<redisReply*>(redisCommandArgv(r, static_cast<int>(call.argv.size()),
                                                          call.argv.data(), call.lens.data())));
    if (!reply || reply->type != REDIS_REPLY_ARRAY) return h;
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
    if (i >= 0) h.Record(static_cast<uint64_t>(ns));
  }
  return h;
}

double RedisThroughput(redisContext* r, const std::string& sha, const Workload& w, int batch,
                       int window, double seconds) {
  KeyGen keys(w, 100);
  Call call;
  const std::string hash = "bench:tp:" + w.name;
  auto send = [&] {
    call.Build(sha, hash, keys, batch);
    redisAppendCommandArgv(r, static_cast<int>(call.argv.size()), call.argv.data(),
                           call.lens.data());
  };
  for (int i = 0; i < window; ++i) send();
  uint64_t done = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end = After(t0, seconds);
  int outstanding = window;
  while (outstanding > 0) {
    void* raw = nullptr;
    if (redisGetReply(r, &raw) != REDIS_OK) return 0;
    Reply reply(static_cast<redisReply*>(raw));
    --outstanding;
    if (reply->type == REDIS_REPLY_ARRAY) done += reply->elements;
    if (Clock::now() < end) {
      send();
      ++outstanding;
    }
  }
  return static_cast<double>(done) / SecondsSince(t0);
}

double RedisAgreement(redisContext* r, const std::string& sha, const Workload& w) {
  EstimatorTable table = *EstimatorTable::Create(w.entries, *CcBetaRule::Create({}), 0.0);
  KeyGen gen(w, 11);
  Call call;
  call.Build(sha, "bench:check", gen, 2000);
  Reply del(static_cast<redisReply*>(redisCommand(r, "DEL bench:check")));
  Reply reply(static_cast<redisReply*>(
      redisCommandArgv(r, static_cast<int>(call.argv.size()), call.argv.data(), call.lens.data())));
  if (!reply || reply->type != REDIS_REPLY_ARRAY || reply->elements != 2000) return -1;
  // The same pairs again, for the core.
  KeyGen again(w, 11);
  std::vector<uint64_t> keys(2000), counts(keys.size());
  std::vector<double> values(keys.size()), estimates(keys.size()), betas(keys.size()),
      ccs(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) {
    keys[i] = again.Next();
    values[i] = again.Value();
  }
  if (!table
           .Apply(keys, values,
                  {absl::MakeSpan(estimates), absl::MakeSpan(betas), absl::MakeSpan(ccs),
                   absl::MakeSpan(counts)})
           .ok()) {
    return -1;
  }
  double worst = 0;
  for (size_t i = 0; i < keys.size(); ++i) {
    worst = std::max(worst, std::abs(std::stod(reply->element[i]->str) - estimates[i]));
  }
  return worst;
}

}  // namespace ccbeta::bench
