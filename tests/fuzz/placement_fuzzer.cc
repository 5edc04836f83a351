// libFuzzer target: a table's placement as etcd holds it (issue 21), which
// anyone with access to etcd may have written. Invariants: parsing any
// bytes returns (never crashes, never loops); what it accepts is a
// placement as PlacementJson writes it (its in-sync set a subset of its
// replicas, in their order), which parses back to itself; and
// what PlacementJson writes of it, it accepts. A failure aborts, and
// libFuzzer keeps the input.

#include <cstdint>
#include <cstdlib>
#include <string>

#include "absl/container/flat_hash_set.h"
#include "server/cluster/node_registration.h"
#include "server/cluster/placement.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using ccbeta::cluster::Placement;
  const std::string json(reinterpret_cast<const char*>(data), size);
  absl::StatusOr<Placement> p = ccbeta::cluster::ParsePlacement(json);
  if (!p.ok()) {
    if (p.status().code() != absl::StatusCode::kDataLoss) std::abort();
    return 0;
  }
  if (p->epoch < 1 || !ccbeta::cluster::IsNodeId(p->primary)) std::abort();
  absl::flat_hash_set<std::string> seen = {p->primary};
  for (const std::string& r : p->replicas) {
    if (!ccbeta::cluster::IsNodeId(r) || !seen.insert(r).second) std::abort();
  }
  // The in-sync set: a subset of the replicas, in their order.
  size_t at = 0;
  for (const std::string& r : p->in_sync) {
    while (at < p->replicas.size() && p->replicas[at] != r) ++at;
    if (at == p->replicas.size()) std::abort();
    ++at;
  }
  absl::StatusOr<Placement> back =
      ccbeta::cluster::ParsePlacement(ccbeta::cluster::PlacementJson(*p));
  if (!back.ok() || !(*back == *p)) std::abort();
  return 0;
}
