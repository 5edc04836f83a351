#include "server/cluster/etcd_client.h"

#include <grpcpp/grpcpp.h>

#include <cmath>
#include <thread>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "server/cluster/address.h"
#include "server/cluster/blocking_stream.h"

namespace ccbeta::cluster {
namespace {

// etcd's largest lease TTL (lease.MaxLeaseTTL), in seconds.
constexpr int64_t kMaxLeaseSeconds = 9'000'000'000;

absl::Status FromGrpc(const grpc::Status& s, const std::string& endpoint) {
  if (s.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()),
                      absl::StrCat("etcd at ", endpoint, ": ", s.error_message()));
}

bool Unreachable(const grpc::Status& s) { return s.error_code() == grpc::StatusCode::UNAVAILABLE; }

EtcdClient::KeyValue FromProto(const mvccpb::KeyValue& kv) {
  return {kv.key(), kv.value(), kv.create_revision(), kv.mod_revision(), kv.version(), kv.lease()};
}

// The end of the range of keys that start with `prefix`: the prefix with its
// last byte below 0xff raised by one (etcd's GetPrefixRangeEnd); "\0", every
// key from `prefix` on, when all its bytes are 0xff.
std::string PrefixEnd(absl::string_view prefix) {
  std::string end(prefix);
  while (!end.empty()) {
    if (static_cast<unsigned char>(end.back()) < 0xff) {
      end.back() = static_cast<char>(static_cast<unsigned char>(end.back()) + 1);
      return end;
    }
    end.pop_back();
  }
  return std::string(1, '\0');
}

}  // namespace

// A watch on one stream, read by a thread of its own (waiting in a
// BlockingStream, not in a completion queue: blocking_stream.h says why).
class EtcdClient::StreamWatch : public EtcdClient::Watch {
 public:
  StreamWatch(etcdserverpb::Watch::Stub* stub, std::string endpoint,
              etcdserverpb::WatchCreateRequest create, WatchCallbacks callbacks)
      : stub_(stub),
        endpoint_(std::move(endpoint)),
        create_(std::move(create)),
        callbacks_(std::move(callbacks)) {
    thread_ = std::thread([this] { Run(); });
  }
  ~StreamWatch() override {
    stopping_.store(true);
    ctx_.TryCancel();
    thread_.join();
  }

 private:
  void Run() {
    auto stream =
        std::make_unique<BlockingStream<etcdserverpb::WatchRequest, etcdserverpb::WatchResponse>>(
            &ctx_, [this](grpc::ClientContext* ctx, auto* reactor) {
              stub_->async()->Watch(ctx, reactor);
            });
    etcdserverpb::WatchRequest request;
    *request.mutable_create_request() = create_;
    absl::Status end;
    etcdserverpb::WatchResponse response;
    if (stream->Write(request)) {
      while (!stopping_.load() && stream->Read(&response)) {
        if (response.canceled()) {
          end = Cancelled(response);
          break;
        }
        if (response.events_size() == 0) continue;  // created, or progress
        std::vector<Event> events;
        events.reserve(response.events_size());
        for (const mvccpb::Event& e : response.events()) {
          const Event::Type type =
              e.type() == mvccpb::Event::DELETE ? Event::Type::kDelete : Event::Type::kPut;
          events.push_back({type, FromProto(e.kv())});
        }
        if (callbacks_.on_events) {
          callbacks_.on_events(std::move(events), response.header().revision());
        }
      }
    }
    // Ended by etcd (a member gone: its status), or by this side (a
    // cancelled watch, or the Watch destroyed): then the stream is still
    // open, and Finish waits for it.
    if (!end.ok() || stopping_.load()) ctx_.TryCancel();
    const grpc::Status status = stream->Finish();
    if (stopping_.load()) return;
    if (end.ok()) {
      end = status.ok()
                ? absl::UnavailableError(absl::StrCat("etcd at ", endpoint_, " ended the watch"))
                : FromGrpc(status, endpoint_);
    }
    if (callbacks_.on_end) callbacks_.on_end(end);
  }

  absl::Status Cancelled(const etcdserverpb::WatchResponse& response) const {
    if (response.compact_revision() > 0) {
      return absl::OutOfRangeError(
          absl::StrCat("etcd at ", endpoint_, " has compacted the revisions before ",
                       response.compact_revision(), ": read again and watch from there"));
    }
    return absl::AbortedError(
        absl::StrCat("etcd at ", endpoint_, " cancelled the watch: ", response.cancel_reason()));
  }

  etcdserverpb::Watch::Stub* const stub_;
  const std::string endpoint_;
  const etcdserverpb::WatchCreateRequest create_;
  const WatchCallbacks callbacks_;
  grpc::ClientContext ctx_;
  std::atomic<bool> stopping_{false};
  std::thread thread_;  // last: started once the rest is
};

absl::StatusOr<std::unique_ptr<EtcdClient>> EtcdClient::Connect(const Options& options) {
  if (options.endpoints.empty()) return absl::InvalidArgumentError("no etcd endpoints");
  if (options.timeout <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("the etcd timeout must be positive");
  }
  std::vector<Member> members;
  for (const std::string& given : options.endpoints) {
    // etcd's own tools take URLs; the scheme must agree with the TLS.
    const bool https = absl::StartsWith(given, "https://");
    const bool http = absl::StartsWith(given, "http://");
    if ((https && options.credentials == nullptr) || (http && options.credentials != nullptr)) {
      return absl::InvalidArgumentError(
          absl::StrCat("etcd endpoint \"", absl::CHexEscape(given.substr(0, 200)), "\": ",
                       https ? "https:// needs TLS (--etcd_ca)"
                             : "http:// is plaintext, but TLS is on (--etcd_ca)"));
    }
    const std::string endpoint = https ? given.substr(8) : http ? given.substr(7) : given;
    if (absl::Status s = CheckAddress("etcd endpoint", endpoint); !s.ok()) return s;
    // A member that was away is tried again within a second once it is
    // back, not after gRPC's default backoff (up to 120 s): a node's
    // lease renewals must reach it within their period.
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
    args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 100);
    args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
    std::shared_ptr<grpc::Channel> channel = grpc::CreateCustomChannel(
        endpoint,
        options.credentials != nullptr ? options.credentials : grpc::InsecureChannelCredentials(),
        args);
    members.push_back({endpoint, etcdserverpb::KV::NewStub(channel),
                       etcdserverpb::Lease::NewStub(channel),
                       etcdserverpb::Watch::NewStub(channel)});
  }
  return std::unique_ptr<EtcdClient>(new EtcdClient(options, std::move(members)));
}

absl::Status EtcdClient::OnSomeMember(
    const std::function<grpc::Status(Member&, grpc::ClientContext&)>& call) {
  const size_t first = current_.load(std::memory_order_relaxed);
  std::vector<std::string> tried;
  grpc::Status last;
  for (size_t i = 0; i < members_.size(); ++i) {
    const size_t index = (first + i) % members_.size();
    Member& m = members_[index];
    grpc::ClientContext ctx;
    ctx.set_deadline(absl::ToChronoTime(absl::Now() + options_.timeout));
    last = call(m, ctx);
    if (!Unreachable(last)) {
      current_.store(index, std::memory_order_relaxed);
      return FromGrpc(last, m.endpoint);
    }
    tried.push_back(absl::StrCat(m.endpoint, " (", last.error_message(), ")"));
  }
  return absl::UnavailableError(
      absl::StrCat("no etcd member answered: ", absl::StrJoin(tried, ", ")));
}

absl::StatusOr<int64_t> EtcdClient::Put(absl::string_view key, absl::string_view value,
                                        int64_t lease) {
  etcdserverpb::PutRequest req;
  req.set_key(std::string(key));
  req.set_value(std::string(value));
  req.set_lease(lease);
  etcdserverpb::PutResponse resp;
  absl::Status s = OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.kv->Put(&ctx, req, &resp); });
  if (!s.ok()) return s;
  return resp.header().revision();
}

absl::StatusOr<std::optional<EtcdClient::KeyValue>> EtcdClient::Get(absl::string_view key) {
  etcdserverpb::RangeRequest req;
  req.set_key(std::string(key));
  etcdserverpb::RangeResponse resp;
  absl::Status s = OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.kv->Range(&ctx, req, &resp); });
  if (!s.ok()) return s;
  if (resp.kvs_size() == 0) return std::optional<KeyValue>();
  return std::optional<KeyValue>(FromProto(resp.kvs(0)));
}

absl::StatusOr<EtcdClient::Range> EtcdClient::GetPrefix(absl::string_view prefix) {
  if (prefix.empty()) return absl::InvalidArgumentError("an empty prefix would read every key");
  etcdserverpb::RangeRequest req;
  req.set_key(std::string(prefix));
  req.set_range_end(PrefixEnd(prefix));
  etcdserverpb::RangeResponse resp;
  absl::Status s = OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.kv->Range(&ctx, req, &resp); });
  if (!s.ok()) return s;
  Range range;
  range.revision = resp.header().revision();
  for (const mvccpb::KeyValue& kv : resp.kvs()) range.kvs.push_back(FromProto(kv));
  return range;
}

namespace {
// A compare that `key` was last written at `mod_revision` (0: absent, as
// created at revision 0).
etcdserverpb::Compare WrittenAt(absl::string_view key, int64_t mod_revision) {
  etcdserverpb::Compare compare;
  compare.set_key(std::string(key));
  compare.set_result(etcdserverpb::Compare::EQUAL);
  if (mod_revision == 0) {
    compare.set_target(etcdserverpb::Compare::CREATE);
    compare.set_create_revision(0);
  } else {
    compare.set_target(etcdserverpb::Compare::MOD);
    compare.set_mod_revision(mod_revision);
  }
  return compare;
}
}  // namespace

absl::StatusOr<std::optional<int64_t>> EtcdClient::Txn(etcdserverpb::TxnRequest& request) {
  etcdserverpb::TxnResponse resp;
  absl::Status s = OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.kv->Txn(&ctx, request, &resp); });
  if (!s.ok()) return s;
  if (!resp.succeeded()) return std::optional<int64_t>();
  return std::optional<int64_t>(resp.header().revision());
}

absl::StatusOr<bool> EtcdClient::PutIf(etcdserverpb::Compare compare, absl::string_view key,
                                       absl::string_view value, int64_t lease) {
  etcdserverpb::TxnRequest req;
  compare.set_key(std::string(key));
  *req.add_compare() = std::move(compare);
  etcdserverpb::PutRequest* put = req.add_success()->mutable_request_put();
  put->set_key(std::string(key));
  put->set_value(std::string(value));
  put->set_lease(lease);
  absl::StatusOr<std::optional<int64_t>> done = Txn(req);
  if (!done.ok()) return done.status();
  return done->has_value();
}

absl::StatusOr<std::optional<int64_t>> EtcdClient::PutIfModRevisions(
    absl::string_view key, absl::string_view value, int64_t mod_revision,
    const std::vector<std::pair<std::string, int64_t>>& conditions, int64_t lease) {
  etcdserverpb::TxnRequest req;
  *req.add_compare() = WrittenAt(key, mod_revision);
  for (const auto& [k, revision] : conditions) *req.add_compare() = WrittenAt(k, revision);
  etcdserverpb::PutRequest* put = req.add_success()->mutable_request_put();
  put->set_key(std::string(key));
  put->set_value(std::string(value));
  put->set_lease(lease);
  return Txn(req);
}

absl::StatusOr<bool> EtcdClient::PutIfAbsent(absl::string_view key, absl::string_view value,
                                             int64_t lease) {
  return PutIfModRevision(key, value, 0, lease);
}

absl::StatusOr<bool> EtcdClient::PutIfModRevision(absl::string_view key, absl::string_view value,
                                                  int64_t mod_revision, int64_t lease) {
  return PutIf(WrittenAt(key, mod_revision), key, value, lease);
}

absl::StatusOr<bool> EtcdClient::Delete(absl::string_view key, int64_t* revision) {
  etcdserverpb::DeleteRangeRequest req;
  req.set_key(std::string(key));
  etcdserverpb::DeleteRangeResponse resp;
  absl::Status s = OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.kv->DeleteRange(&ctx, req, &resp); });
  if (!s.ok()) return s;
  if (revision != nullptr) *revision = resp.header().revision();
  return resp.deleted() > 0;
}

absl::StatusOr<bool> EtcdClient::DeleteIfModRevision(absl::string_view key, int64_t mod_revision) {
  if (mod_revision < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("a key's revision is 1 or more, not ", mod_revision));
  }
  etcdserverpb::TxnRequest req;
  *req.add_compare() = WrittenAt(key, mod_revision);
  req.add_success()->mutable_request_delete_range()->set_key(std::string(key));
  absl::StatusOr<std::optional<int64_t>> done = Txn(req);
  if (!done.ok()) return done.status();
  return done->has_value();
}

absl::Status EtcdClient::Compact(int64_t revision) {
  etcdserverpb::CompactionRequest req;
  req.set_revision(revision);
  etcdserverpb::CompactionResponse resp;
  return OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.kv->Compact(&ctx, req, &resp); });
}

absl::StatusOr<std::unique_ptr<EtcdClient::Watch>> EtcdClient::WatchPrefix(
    absl::string_view prefix, int64_t start_revision, WatchCallbacks callbacks) {
  if (prefix.empty()) return absl::InvalidArgumentError("an empty prefix would watch every key");
  if (start_revision < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("a watch starts at revision 0 (now) or later, not ", start_revision));
  }
  etcdserverpb::WatchCreateRequest create;
  create.set_key(std::string(prefix));
  create.set_range_end(PrefixEnd(prefix));
  create.set_start_revision(start_revision);
  Member& m = members_[current_.load(std::memory_order_relaxed) % members_.size()];
  return std::unique_ptr<Watch>(
      new StreamWatch(m.watch.get(), m.endpoint, std::move(create), std::move(callbacks)));
}

absl::StatusOr<int64_t> EtcdClient::GrantLease(absl::Duration ttl) {
  const double seconds = std::ceil(absl::ToDoubleSeconds(ttl));
  if (!(seconds >= 1) || seconds > static_cast<double>(kMaxLeaseSeconds)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "a lease's TTL must be 1 s to ", kMaxLeaseSeconds, " s, not ", absl::FormatDuration(ttl)));
  }
  etcdserverpb::LeaseGrantRequest req;
  req.set_ttl(static_cast<int64_t>(seconds));
  etcdserverpb::LeaseGrantResponse resp;
  absl::Status s = OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.lease->LeaseGrant(&ctx, req, &resp); });
  if (!s.ok()) return s;
  if (!resp.error().empty()) return absl::InternalError(absl::StrCat("etcd: ", resp.error()));
  return resp.id();
}

absl::StatusOr<absl::Duration> EtcdClient::KeepAlive(int64_t lease) {
  etcdserverpb::LeaseKeepAliveResponse resp;
  absl::Status s = OnSomeMember([&](Member& m, grpc::ClientContext& ctx) {
    BlockingStream<etcdserverpb::LeaseKeepAliveRequest, etcdserverpb::LeaseKeepAliveResponse>
        stream(&ctx, [&m](grpc::ClientContext* c, auto* reactor) {
          m.lease->async()->LeaseKeepAlive(c, reactor);
        });
    etcdserverpb::LeaseKeepAliveRequest req;
    req.set_id(lease);
    // A failed write or read shows in Finish's status.
    if (stream.Write(req)) stream.Read(&resp);
    ctx.TryCancel();  // etcd keeps the stream open for more
    grpc::Status status = stream.Finish();
    return status.error_code() == grpc::StatusCode::CANCELLED && resp.id() == lease
               ? grpc::Status::OK
               : status;
  });
  if (!s.ok()) return s;
  if (resp.ttl() <= 0) {
    return absl::NotFoundError(absl::StrCat("etcd lease ", lease, " has expired or never was"));
  }
  return absl::Seconds(resp.ttl());
}

absl::Status EtcdClient::RevokeLease(int64_t lease) {
  etcdserverpb::LeaseRevokeRequest req;
  req.set_id(lease);
  etcdserverpb::LeaseRevokeResponse resp;
  return OnSomeMember(
      [&](Member& m, grpc::ClientContext& ctx) { return m.lease->LeaseRevoke(&ctx, req, &resp); });
}

}  // namespace ccbeta::cluster
