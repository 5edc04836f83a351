#include "server/cluster/placement.h"

#include <openssl/sha.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <utility>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"
#include "nlohmann/json.hpp"
#include "server/cluster/node_registration.h"

namespace ccbeta::cluster {
namespace {

// The node's weight for the table: the first 8 bytes of
// SHA-256(len(table) table node), big-endian. The length keeps ("ab", "c")
// and ("a", "bc") apart.
uint64_t Weight(absl::string_view table, absl::string_view node) {
  const std::string bytes = absl::StrCat(table.size(), ":", table, node);
  std::array<unsigned char, SHA256_DIGEST_LENGTH> hash;
  SHA256(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), hash.data());
  uint64_t w = 0;
  for (int i = 0; i < 8; ++i) w = (w << 8) | hash[i];
  return w;
}

absl::Status Bad(absl::string_view what) {
  return absl::DataLossError(absl::StrCat("a stored placement ", what));
}

}  // namespace

absl::StatusOr<Placement> ChoosePlacement(absl::string_view table,
                                          const std::vector<std::string>& nodes, int replicas) {
  if (nodes.empty()) return absl::InvalidArgumentError("no live node to place a table on");
  if (replicas < 0) return absl::InvalidArgumentError("a negative number of replicas");
  std::vector<std::pair<uint64_t, std::string>> weighed;
  absl::flat_hash_set<std::string> seen;
  for (const std::string& node : nodes) {
    if (seen.insert(node).second) weighed.emplace_back(Weight(table, node), node);
  }
  // Heaviest first; a tie (2^-64) goes to the smaller id.
  std::sort(weighed.begin(), weighed.end(), [](const auto& a, const auto& b) {
    return a.first != b.first ? a.first > b.first : a.second < b.second;
  });
  Placement p;
  p.primary = weighed[0].second;
  const size_t n = std::min(weighed.size() - 1, static_cast<size_t>(replicas));
  for (size_t i = 1; i <= n; ++i) p.replicas.push_back(weighed[i].second);
  return p;
}

bool Placement::InSync(absl::string_view node) const {
  return std::find(in_sync.begin(), in_sync.end(), node) != in_sync.end();
}

std::string PlacementJson(const Placement& placement) {
  return nlohmann::json{{"primary", placement.primary},
                        {"replicas", placement.replicas},
                        {"in_sync", placement.in_sync},
                        {"epoch", placement.epoch}}
      .dump();
}

absl::StatusOr<Placement> ParsePlacement(absl::string_view json) {
  // Not UTF-8, not JSON, or nested past the parser's limits: discarded.
  nlohmann::json j = nlohmann::json::parse(json.begin(), json.end(), nullptr, false);
  if (j.is_discarded() || !j.is_object()) return Bad("is not a JSON object");
  const auto primary = j.find("primary");
  const auto replicas = j.find("replicas");
  const auto in_sync = j.find("in_sync");
  const auto epoch = j.find("epoch");
  if (j.size() != (in_sync == j.end() ? 3u : 4u)) {
    return Bad("has other fields than primary, replicas, in_sync and epoch");
  }
  if (primary == j.end() || !primary->is_string() || !IsNodeId(primary->get<std::string>())) {
    return Bad("has no primary node id");
  }
  if (epoch == j.end() || !epoch->is_number_integer() || epoch->get<int64_t>() < 1) {
    return Bad("has no epoch of 1 or more");
  }
  if (replicas == j.end() || !replicas->is_array()) return Bad("has no list of replicas");
  Placement p;
  p.primary = primary->get<std::string>();
  p.epoch = epoch->get<int64_t>();
  absl::flat_hash_set<std::string> seen = {p.primary};
  for (const nlohmann::json& r : *replicas) {
    if (!r.is_string() || !IsNodeId(r.get<std::string>())) return Bad("has a bad replica id");
    if (!seen.insert(r.get<std::string>()).second) {
      return Bad("names a node twice among primary and replicas");
    }
    p.replicas.push_back(r.get<std::string>());
  }
  if (in_sync == j.end()) {
    p.in_sync = p.replicas;
    return p;
  }
  if (!in_sync->is_array()) return Bad("has an in_sync that is not a list");
  size_t next = 0;  // in the replicas' order, each once
  for (const nlohmann::json& r : *in_sync) {
    if (!r.is_string()) return Bad("has a bad in_sync id");
    const std::string id = r.get<std::string>();
    while (next < p.replicas.size() && p.replicas[next] != id) ++next;
    if (next == p.replicas.size()) {
      return Bad("has an in_sync that is not a subset of its replicas, in their order");
    }
    p.in_sync.push_back(id);
    ++next;
  }
  return p;
}

Placement Succession(const Placement& from, absl::string_view node) {
  Placement to;
  to.primary = std::string(node);
  for (const std::string& r : from.replicas) {
    to.replicas.push_back(r == node ? from.primary : r);
  }
  to.epoch = from.epoch + 1;
  return to;
}

std::string TableKey(absl::string_view prefix, absl::string_view table) {
  return absl::StrCat(prefix, "/tables/", table);
}

absl::StatusOr<Placement> PlaceTable(EtcdClient& etcd, absl::string_view prefix,
                                     absl::string_view table, const Placement& chosen) {
  const std::string key = TableKey(prefix, table);
  absl::StatusOr<std::optional<int64_t>> won =
      etcd.PutIfModRevisions(key, PlacementJson(chosen), 0, {});
  if (!won.ok()) return won.status();
  if (won->has_value()) {
    Placement placed = chosen;
    placed.mod_revision = **won;
    return placed;
  }
  absl::StatusOr<std::optional<Placement>> stored = ReadPlacement(etcd, prefix, table);
  if (!stored.ok()) return stored.status();
  if (!stored->has_value()) {
    return absl::AbortedError(
        absl::StrCat("the placement of ", key, " was deleted while it was chosen: try again"));
  }
  return **stored;
}

absl::StatusOr<std::optional<Placement>> ReadPlacement(EtcdClient& etcd, absl::string_view prefix,
                                                       absl::string_view table) {
  const std::string key = TableKey(prefix, table);
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> stored = etcd.Get(key);
  if (!stored.ok()) return stored.status();
  if (!stored->has_value()) return std::optional<Placement>();
  absl::StatusOr<Placement> p = ParsePlacement((*stored)->value);
  if (!p.ok()) return absl::DataLossError(absl::StrCat(key, ": ", p.status().message()));
  p->mod_revision = (*stored)->mod_revision;
  return std::optional<Placement>(*std::move(p));
}

absl::StatusOr<bool> ReplacePlacement(EtcdClient& etcd, absl::string_view prefix,
                                      absl::string_view table, const Placement& from, Placement* to,
                                      const std::vector<std::string>& absent) {
  if (from.mod_revision < 1) {
    return absl::InvalidArgumentError("a placement not read from etcd cannot be replaced");
  }
  std::vector<std::pair<std::string, int64_t>> conditions;
  for (const std::string& key : absent) conditions.emplace_back(key, 0);
  absl::StatusOr<std::optional<int64_t>> written = etcd.PutIfModRevisions(
      TableKey(prefix, table), PlacementJson(*to), from.mod_revision, conditions);
  if (!written.ok()) return written.status();
  if (!written->has_value()) return false;
  to->mod_revision = **written;
  return true;
}

}  // namespace ccbeta::cluster
