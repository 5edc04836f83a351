#include "server/cluster/node_registration.h"

#include <unistd.h>

#include <cstdio>
#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "nlohmann/json.hpp"
#include "server/cluster/address.h"

namespace ccbeta::cluster {
namespace {

constexpr size_t kMaxNodeId = 64;

bool NodeIdChar(char c) { return absl::ascii_isalnum(c) || c == '.' || c == '_' || c == '-'; }

absl::Status CheckAdvertise(const std::string& advertise) {
  if (absl::Status s = CheckAddress("--advertise", advertise); !s.ok()) return s;
  const std::string host = advertise.substr(0, advertise.rfind(':'));
  if (host == "0.0.0.0" || host == "[::]" || host == "::" || host == "*") {
    return absl::InvalidArgumentError(
        absl::StrCat("--advertise \"", advertise,
                     "\" is a wildcard address: clients need one they can reach this node at"));
  }
  return absl::OkStatus();
}

}  // namespace

bool IsNodeId(absl::string_view id) {
  if (id.empty() || id.size() > kMaxNodeId) return false;
  for (char c : id) {
    if (!NodeIdChar(c)) return false;
  }
  return true;
}

absl::Status CheckNodeOptions(const NodeOptions& options) {
  if (!IsNodeId(options.node_id)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--node_id must be 1 to ", kMaxNodeId,
        " letters, digits, '.', '_' and '-' (it is part of etcd keys and of redirects)"));
  }
  const std::string& prefix = options.prefix;
  if (prefix.size() < 2 || prefix[0] != '/' || prefix.back() == '/') {
    return absl::InvalidArgumentError(
        absl::StrCat("--etcd_prefix \"", prefix, "\" must start with '/' and not end with it"));
  }
  for (char c : prefix) {
    if (!absl::ascii_isgraph(c)) {
      return absl::InvalidArgumentError("--etcd_prefix must be printable ASCII without spaces");
    }
  }
  if (options.lease_ttl < absl::Seconds(2) || options.lease_ttl > absl::Hours(1)) {
    return absl::InvalidArgumentError(absl::StrCat("--node_lease must be 2s to 1h, not ",
                                                   absl::FormatDuration(options.lease_ttl)));
  }
  return CheckAdvertise(options.advertise);
}

std::string NodeKey(const NodeOptions& options) {
  return absl::StrCat(options.prefix, "/nodes/", options.node_id);
}

absl::StatusOr<int64_t> NodeRegistration::Register(EtcdClient& etcd, const NodeOptions& options,
                                                   const std::string& value) {
  absl::StatusOr<int64_t> lease = etcd.GrantLease(options.lease_ttl);
  if (!lease.ok()) return lease.status();
  const std::string key = NodeKey(options);
  absl::StatusOr<bool> won = etcd.PutIfAbsent(key, value, *lease);
  if (won.ok() && *won) return *lease;
  // Not ours: the lease is of no use (and lapses by itself if this fails).
  etcd.RevokeLease(*lease).IgnoreError();
  if (!won.ok()) return won.status();
  absl::Status free = CheckFree(etcd, options);
  return free.ok() ? absl::AbortedError("the node's key was taken and freed again: try again")
                   : free;
}

absl::Status NodeRegistration::CheckFree(EtcdClient& etcd, const NodeOptions& options) {
  const std::string key = NodeKey(options);
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> kv = etcd.Get(key);
  if (!kv.ok()) return kv.status();
  if (!kv->has_value()) return absl::OkStatus();
  std::string holder = "a live node";
  const nlohmann::json json = nlohmann::json::parse((*kv)->value, nullptr, false);
  if (json.is_object() && json.contains("advertise") && json["advertise"].is_string()) {
    holder = absl::StrCat("a live node serving at ", json["advertise"].get<std::string>());
  }
  return absl::AlreadyExistsError(absl::StrCat(
      "node id \"", options.node_id, "\" is registered in etcd (", key, ") by ", holder,
      ": a second node needs an id of its own, or waits until that node's lease lapses (",
      absl::FormatDuration(options.lease_ttl), " after it died, at most)"));
}

absl::StatusOr<std::unique_ptr<NodeRegistration>> NodeRegistration::Start(
    EtcdClient* etcd, const NodeOptions& options) {
  if (absl::Status s = CheckNodeOptions(options); !s.ok()) return s;
  const std::string value = nlohmann::json{{"node_id", options.node_id},
                                           {"advertise", options.advertise},
                                           {"pid", static_cast<int64_t>(getpid())},
                                           {"registered_unix_ms", absl::ToUnixMillis(absl::Now())}}
                                .dump();
  absl::StatusOr<int64_t> lease = Register(*etcd, options, value);
  if (!lease.ok()) return lease.status();
  return std::unique_ptr<NodeRegistration>(new NodeRegistration(etcd, options, value, *lease));
}

NodeRegistration::NodeRegistration(EtcdClient* etcd, NodeOptions options, std::string value,
                                   int64_t lease)
    : etcd_(etcd),
      options_(std::move(options)),
      key_(NodeKey(options_)),
      value_(std::move(value)),
      lease_(lease) {
  renewer_ = std::thread([this] { Renew(); });
}

NodeRegistration::~NodeRegistration() { Stop().IgnoreError(); }

void NodeRegistration::Renew() {
  const absl::Duration every = options_.lease_ttl / 3;
  bool out_of_touch = false;  // said once, until etcd answers again
  std::string refused;        // the last reason registering again failed, said once
  while (!stop_.WaitForNotificationWithTimeout(every)) {
    if (registered_.load()) {
      absl::StatusOr<absl::Duration> ttl = etcd_->KeepAlive(lease_.load());
      if (ttl.ok()) {
        if (out_of_touch) std::fprintf(stderr, "ccbetad: etcd renews the node's lease again\n");
        out_of_touch = false;
        continue;
      }
      if (!absl::IsNotFound(ttl.status())) {
        if (!out_of_touch) {
          std::fprintf(stderr, "ccbetad: cannot renew the node's lease in etcd: %s\n",
                       ttl.status().ToString().c_str());
        }
        out_of_touch = true;
        continue;
      }
      std::fprintf(stderr,
                   "ccbetad: the node's lease in etcd lapsed: %s is no longer registered; "
                   "registering again\n",
                   key_.c_str());
      registered_.store(false);
      lease_.store(0);
    }
    absl::StatusOr<int64_t> lease = Register(*etcd_, options_, value_);
    if (lease.ok()) {
      lease_.store(*lease);
      registered_.store(true);
      out_of_touch = false;
      refused.clear();
      std::fprintf(stderr, "ccbetad: registered in etcd again as %s\n", key_.c_str());
    } else if (lease.status().ToString() != refused) {
      refused = lease.status().ToString();
      std::fprintf(stderr, "ccbetad: cannot register in etcd again: %s\n", refused.c_str());
    }
  }
}

absl::Status NodeRegistration::Stop() {
  if (stopped_.exchange(true)) return absl::OkStatus();
  stop_.Notify();
  if (renewer_.joinable()) renewer_.join();
  if (!registered_.load()) return absl::OkStatus();
  absl::Status revoked = etcd_->RevokeLease(lease_.load());
  registered_.store(false);
  lease_.store(0);
  return absl::IsNotFound(revoked) ? absl::OkStatus() : revoked;
}

}  // namespace ccbeta::cluster
