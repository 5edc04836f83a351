#include "server/cluster/node_registration.h"

#include <unistd.h>

#include <cstdio>
#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "nlohmann/json.hpp"
#include "server/cluster/address.h"

namespace ccbeta::cluster {
namespace {

constexpr size_t kMaxNodeId = 64;

bool NodeIdChar(char c) { return absl::ascii_isalnum(c) || c == '.' || c == '_' || c == '-'; }

constexpr size_t kMaxPrefix = 256;

}  // namespace

bool IsNodeId(absl::string_view id) {
  if (id.empty() || id.size() > kMaxNodeId || !absl::ascii_isalnum(id[0])) return false;
  for (char c : id) {
    if (!NodeIdChar(c)) return false;
  }
  return true;
}

absl::Status CheckNodeOptions(const NodeOptions& options) {
  if (!IsNodeId(options.node_id)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--node_id must be 1 to ", kMaxNodeId,
        " letters, digits, '.', '_' and '-', starting with a letter or digit (it is part of "
        "etcd keys and of redirects)"));
  }
  const std::string& prefix = options.prefix;
  if (prefix.size() < 2 || prefix.size() > kMaxPrefix || prefix[0] != '/' || prefix.back() == '/') {
    return absl::InvalidArgumentError(
        absl::StrCat("--etcd_prefix must start with '/', not end with it, and have at most ",
                     kMaxPrefix, " bytes"));
  }
  for (char c : prefix) {
    if (!absl::ascii_isgraph(c)) {
      return absl::InvalidArgumentError("--etcd_prefix must be printable ASCII without spaces");
    }
  }
  // Another cluster's nodes or tables would be its own.
  for (absl::string_view segment : absl::StrSplit(prefix.substr(1), '/')) {
    if (segment.empty() || segment == "nodes" || segment == "tables") {
      return absl::InvalidArgumentError(
          "--etcd_prefix may have no empty segment and none named nodes or tables");
    }
  }
  if (options.lease_ttl < absl::Seconds(2) || options.lease_ttl > absl::Hours(1) ||
      options.lease_ttl != absl::Seconds(absl::ToInt64Seconds(options.lease_ttl))) {
    return absl::InvalidArgumentError(
        absl::StrCat("--node_lease must be whole seconds from 2s to 1h (etcd's leases are), not ",
                     absl::FormatDuration(options.lease_ttl)));
  }
  return CheckAddress("--advertise", options.advertise, /*allow_wildcard=*/false);
}

std::string NodeKey(const NodeOptions& options) { return NodeKey(options.prefix, options.node_id); }

std::string NodeKey(absl::string_view prefix, absl::string_view node_id) {
  return absl::StrCat(prefix, "/nodes/", node_id);
}

std::string DrainPrefix(absl::string_view prefix) { return absl::StrCat(prefix, "/drain/"); }

absl::StatusOr<NodeRegistration::Registered> NodeRegistration::Register(EtcdClient& etcd,
                                                                        const NodeOptions& options,
                                                                        const std::string& value) {
  Registered r;
  r.asked = std::chrono::steady_clock::now();
  absl::StatusOr<int64_t> lease = etcd.GrantLease(options.lease_ttl);
  if (!lease.ok()) return lease.status();
  r.lease = *lease;
  const std::string key = NodeKey(options);
  absl::StatusOr<std::optional<int64_t>> won = etcd.PutIfModRevisions(key, value, 0, {}, *lease);
  if (won.ok() && won->has_value()) {
    r.revision = **won;
    return r;
  }
  // Not ours: the lease is of no use (and lapses by itself if this fails).
  etcd.RevokeLease(*lease).IgnoreError();
  if (!won.ok()) return won.status();
  absl::Status free = CheckFree(etcd, options);
  return free.ok() ? absl::AbortedError("the node's key was taken and freed again: try again")
                   : free;
}

void NodeRegistration::HeldFrom(std::chrono::steady_clock::time_point asked, absl::Duration ttl) {
  // etcd counts the TTL from when it got the request, after `asked`; a
  // fifth of it to spare covers clocks that run at different rates.
  const absl::Duration held = std::min(ttl, options_.lease_ttl) * 4 / 5;
  const int64_t until =
      std::chrono::duration_cast<std::chrono::nanoseconds>(asked.time_since_epoch()).count() +
      absl::ToInt64Nanoseconds(held);
  int64_t now = held_until_ns_.load();
  while (until > now && !held_until_ns_.compare_exchange_weak(now, until)) {
  }
}

bool NodeRegistration::LeaseHeld() const {
  const int64_t now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::steady_clock::now().time_since_epoch())
                          .count();
  return registered_.load() && now < held_until_ns_.load();
}

absl::Status NodeRegistration::CheckFree(EtcdClient& etcd, const NodeOptions& options) {
  const std::string key = NodeKey(options);
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> kv = etcd.Get(key);
  if (!kv.ok()) return kv.status();
  if (!kv->has_value()) return absl::OkStatus();
  if ((*kv)->lease == 0) {
    return absl::AlreadyExistsError(absl::StrCat(
        "node id \"", options.node_id, "\" is held in etcd by ", key,
        ", a key under no lease (written by hand?), which never lapses: delete it (etcdctl del ",
        key, ") if no node runs as ", options.node_id));
  }
  std::string holder = "a live node";
  const nlohmann::json json = nlohmann::json::parse((*kv)->value, nullptr, false);
  if (json.is_object() && json.contains("advertise") && json["advertise"].is_string()) {
    // As etcd holds it: escaped, and cut short.
    holder =
        absl::StrCat("a live node serving at \"",
                     absl::CHexEscape(json["advertise"].get<std::string>().substr(0, 200)), "\"");
  }
  return absl::AlreadyExistsError(absl::StrCat(
      "node id \"", options.node_id, "\" is registered in etcd (", key, ") by ", holder,
      ": a second node needs an id of its own, or waits until that node's lease lapses (its "
      "TTL after it died, at most)"));
}

absl::StatusOr<std::unique_ptr<NodeRegistration>> NodeRegistration::Start(
    EtcdClient* etcd, const NodeOptions& options,
    std::function<void(const absl::Status&)> on_displaced) {
  if (absl::Status s = CheckNodeOptions(options); !s.ok()) return s;
  const std::string value = nlohmann::json{{"node_id", options.node_id},
                                           {"advertise", options.advertise},
                                           {"pid", static_cast<int64_t>(getpid())},
                                           {"registered_unix_ms", absl::ToUnixMillis(absl::Now())}}
                                .dump();
  absl::StatusOr<Registered> registered = Register(*etcd, options, value);
  if (!registered.ok()) return registered.status();
  return std::unique_ptr<NodeRegistration>(
      new NodeRegistration(etcd, options, value, *registered, std::move(on_displaced)));
}

NodeRegistration::NodeRegistration(EtcdClient* etcd, NodeOptions options, std::string value,
                                   const Registered& registered,
                                   std::function<void(const absl::Status&)> on_displaced)
    : etcd_(etcd),
      options_(std::move(options)),
      key_(NodeKey(options_)),
      value_(std::move(value)),
      lease_(registered.lease),
      registered_revision_(registered.revision),
      on_displaced_(std::move(on_displaced)) {
  HeldFrom(registered.asked, options_.lease_ttl);
  renewer_ = std::thread([this] { Renew(); });
}

NodeRegistration::~NodeRegistration() { Stop().IgnoreError(); }

namespace {
// Whether `key` is held under a lease (a live node's registration).
bool HeldUnderALease(EtcdClient& etcd, const std::string& key) {
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> kv = etcd.Get(key);
  return kv.ok() && kv->has_value() && (*kv)->lease != 0;
}
}  // namespace

void NodeRegistration::Renew() {
  const absl::Duration every = options_.lease_ttl / 3;
  bool out_of_touch = false;  // said once, until etcd answers again
  std::string refused;        // the last reason registering again failed, said once
  while (!stop_.WaitForNotificationWithTimeout(every)) {
    if (registered_.load()) {
      const auto asked = std::chrono::steady_clock::now();
      absl::StatusOr<absl::Duration> ttl = etcd_->KeepAlive(lease_.load());
      if (ttl.ok()) {
        HeldFrom(asked, *ttl);
        if (out_of_touch) std::fprintf(stderr, "ccbetad: etcd renews the node's lease again\n");
        out_of_touch = false;
        if (!CheckOwnKey()) return;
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
    absl::StatusOr<Registered> lease = Register(*etcd_, options_, value_);
    if (lease.ok()) {
      lease_.store(lease->lease);
      registered_revision_.store(lease->revision);
      HeldFrom(lease->asked, options_.lease_ttl);
      registered_.store(true);
      out_of_touch = false;
      refused.clear();
      std::fprintf(stderr, "ccbetad: registered in etcd again as %s\n", key_.c_str());
    } else if (absl::IsAlreadyExists(lease.status()) && HeldUnderALease(*etcd_, key_)) {
      Displaced(lease.status());
      return;
    } else if (lease.status().ToString() != refused) {
      refused = lease.status().ToString();
      std::fprintf(stderr, "ccbetad: cannot register in etcd again: %s\n", refused.c_str());
    }
  }
}

void NodeRegistration::Displaced(const absl::Status& why) {
  std::fprintf(stderr,
               "ccbetad: another node registered this node's id while it was out of touch (%s): "
               "this one stops, so that no id is served by two processes\n",
               std::string(why.message()).c_str());
  registered_.store(false);
  lease_.store(0);
  if (on_displaced_) on_displaced_(why);
}

bool NodeRegistration::CheckOwnKey() {
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> kv = etcd_->Get(key_);
  if (!kv.ok()) return true;  // the renewal worked: the next one looks again
  const int64_t lease = lease_.load();
  if (kv->has_value() && (*kv)->lease == lease) {
    // Ours, unless its value was overwritten under our lease.
    if ((*kv)->value != value_ && etcd_->Put(key_, value_, lease).ok()) {
      std::fprintf(stderr, "ccbetad: the node's key %s was overwritten in etcd: written again\n",
                   key_.c_str());
    }
    return true;
  }
  if (!kv->has_value()) {
    absl::StatusOr<bool> won = etcd_->PutIfAbsent(key_, value_, lease);
    if (won.ok() && *won) {
      std::fprintf(stderr, "ccbetad: the node's key %s was deleted from etcd: written again\n",
                   key_.c_str());
    }
    return true;  // taken meanwhile, or etcd gone: the next renewal looks again
  }
  if ((*kv)->lease != 0) {
    etcd_->RevokeLease(lease).IgnoreError();
    Displaced(absl::AlreadyExistsError(
        absl::StrCat("its key ", key_, " is held by lease ", (*kv)->lease)));
    return false;
  }
  // Someone else's now: this node is not registered until the id is free.
  std::fprintf(stderr,
               "ccbetad: the node's key %s in etcd is held by a key under no lease (written by "
               "hand?) now: this node is not registered until it is free\n",
               key_.c_str());
  registered_.store(false);
  lease_.store(0);
  etcd_->RevokeLease(lease).IgnoreError();
  return true;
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
