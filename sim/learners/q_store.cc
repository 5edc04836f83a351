#include "sim/learners/q_store.h"

#include <algorithm>

#include "absl/strings/str_cat.h"

namespace ccbeta::learners {

double QStore::Max(int state) const {
  double best = Get(state, 0);
  for (int a = 1; a < actions(); ++a) best = std::max(best, Get(state, a));
  return best;
}

absl::StatusOr<std::unique_ptr<LocalQStore>> LocalQStore::Create(int states, int actions,
                                                                 const StepSizeRule& rule) {
  absl::StatusOr<EstimatorTable> table =
      EstimatorTable::Create(static_cast<uint64_t>(states) * actions, rule, 0.0);
  if (!table.ok()) return table.status();
  return std::unique_ptr<LocalQStore>(new LocalQStore(states, actions, std::move(*table)));
}

double LocalQStore::Get(int state, int action) const {
  return table_.entry(static_cast<uint64_t>(state) * actions_ + action).estimate;
}

absl::Status LocalQStore::Update(absl::Span<const uint64_t> keys,
                                 absl::Span<const double> values) {
  return table_.Apply(keys, values);
}

absl::StatusOr<std::unique_ptr<RemoteQStore>> RemoteQStore::Create(
    Client* client, const std::string& name, int states, int actions, const v1::Rule& rule,
    const std::string& producer_id, const Options& options) {
  v1::Table spec;
  spec.set_name(name);
  spec.add_shape(static_cast<uint32_t>(states));
  spec.add_shape(static_cast<uint32_t>(actions));
  *spec.mutable_rule() = rule;
  spec.set_description("a learner's Q(state, action)");
  absl::StatusOr<v1::Table> table = client->CreateTable(spec);
  if (!table.ok()) return table.status();
  std::unique_ptr<RemoteQStore> store(new RemoteQStore(client, states, actions, name));
  // A table never updated holds its initial estimates, as the mirror does.
  if (table->total_updates() > 0) {
    if (options.fresh) {
      absl::StatusOr<v1::Table> reset = client->ResetTable(name);
      if (!reset.ok()) return reset.status();
    } else if (absl::Status s = store->Refresh(); !s.ok()) {
      return s;
    }
  }
  LockstepStream::Options stream_options;
  stream_options.producer_id = producer_id;
  stream_options.table = name;
  stream_options.timeout = options.timeout;
  stream_options.initial_backoff = std::min(absl::Milliseconds(20), options.timeout / 4);
  absl::StatusOr<std::unique_ptr<LockstepStream>> stream =
      LockstepStream::Open(client, stream_options);
  if (!stream.ok()) return stream.status();
  store->stream_ = std::move(*stream);
  return store;
}

absl::Status RemoteQStore::Refresh() {
  return client_->Scan(table_, 0, 0, [this](const v1::ScanResponse& page) {
    for (const v1::Entry& e : page.entries()) {
      if (e.key() < mirror_.size()) mirror_[e.key()] = e.estimate();
    }
  });
}

absl::Status RemoteQStore::Update(absl::Span<const uint64_t> keys,
                                  absl::Span<const double> values) {
  // The result comes back before the next action: it must see the updates.
  absl::StatusOr<UpdateStream::Result> r = stream_->Apply(table_, keys, values);
  if (r.ok() || absl::IsUnavailable(r.status())) pairs_ += keys.size();  // applied, or kept
  if (!r.ok()) return r.status();
  // The server's estimates after each pair, in order: the last one written
  // for a key is its current value.
  for (size_t i = 0; i < r->estimates.size(); ++i) mirror_[r->keys[i]] = r->estimates[i];
  return absl::OkStatus();
}

}  // namespace ccbeta::learners
