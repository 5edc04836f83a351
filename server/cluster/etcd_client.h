// `EtcdClient`: the calls of etcd's v3 API that cluster mode builds on (issue
// 21), over etcd's own gRPC API (the stubs are generated from the .proto
// files Debian ships: proto/etcd/). Keys and values are bytes, passed
// through as they are.
//
//   EtcdClient::Options options;
//   options.endpoints = {"127.0.0.1:2379", "127.0.0.1:22379"};
//   auto etcd = EtcdClient::Connect(options);
//   auto lease = (*etcd)->GrantLease(absl::Seconds(5));
//   auto won = (*etcd)->PutIfAbsent("/ccbeta/nodes/a", "10.0.0.1:50051", *lease);
//
// Several endpoints are members of one etcd cluster: a call that cannot
// reach one (UNAVAILABLE) is tried on the next, each at most once a call,
// as etcd's own client does. One that took longer than `timeout` is not:
// its member may have applied it. So a conditional write that returns
// false, or an error, after a member went away may still have been applied
// by it: read the key back to know whose value it holds. Errors keep etcd's
// status code
// (InvalidArgument for an empty key or a request past etcd's size limit,
// NotFound for a lease that expired, Unavailable when no member answered,
// DeadlineExceeded when one took longer than `timeout`), with the message
// naming the endpoint.
//
// Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_ETCD_CLIENT_H_
#define CCBETA_SERVER_CLUSTER_ETCD_CLIENT_H_

#include <grpcpp/security/credentials.h>

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/time/time.h"
#include "etcd/etcdserver/etcdserverpb/rpc.grpc.pb.h"

namespace ccbeta::cluster {

class EtcdClient {
 public:
  struct Options {
    // host:port of each member, as in etcd's --advertise-client-urls
    // without the scheme (http:// or https:// is taken and dropped), or
    // unix:PATH (etcd's unix://NAME or unixs://NAME listens on NAME in its
    // working folder).
    std::vector<std::string> endpoints;
    // TLS to every member (etcd's --cert-file, with --client-cert-auth a
    // client certificate too); null: plaintext. An https:// endpoint needs
    // it, an http:// one is refused with it.
    std::shared_ptr<grpc::ChannelCredentials> credentials;
    // Each call's limit on one member.
    absl::Duration timeout = absl::Seconds(5);
  };

  struct KeyValue {
    std::string key;
    std::string value;
    int64_t create_revision = 0;  // the revision that created it
    int64_t mod_revision = 0;     // the revision that last wrote it
    int64_t version = 0;          // writes since it was created
    int64_t lease = 0;            // the lease it is attached to; 0: none
  };

  // InvalidArgument for no endpoints or one that is not host:port. Does not
  // wait for a member to answer: the first call does.
  static absl::StatusOr<std::unique_ptr<EtcdClient>> Connect(const Options& options);

  // Writes `key`, attached to `lease` (0: none); returns the revision of the
  // write. NotFound when the lease is not granted (or expired).
  absl::StatusOr<int64_t> Put(absl::string_view key, absl::string_view value, int64_t lease = 0);
  // The key, or nullopt when it does not exist.
  absl::StatusOr<std::optional<KeyValue>> Get(absl::string_view key);
  // Every key starting with `prefix` (not empty), in key order, and the
  // store's revision they were read at.
  struct Range {
    std::vector<KeyValue> kvs;
    int64_t revision = 0;
  };
  absl::StatusOr<Range> GetPrefix(absl::string_view prefix);

  // Transactions on one key. Each returns whether it wrote (false: the
  // condition did not hold, and nothing changed).
  // Writes `key` only if it does not exist.
  absl::StatusOr<bool> PutIfAbsent(absl::string_view key, absl::string_view value,
                                   int64_t lease = 0);
  // Writes `key` only if its last write was at `mod_revision` (0: only if it
  // does not exist).
  absl::StatusOr<bool> PutIfModRevision(absl::string_view key, absl::string_view value,
                                        int64_t mod_revision, int64_t lease = 0);
  // Writes `key` only if its last write was at `mod_revision` (0: only if it
  // does not exist) and each of `conditions` (a key and a mod_revision, 0:
  // absent) holds: the write's revision, or nullopt when one did not hold.
  absl::StatusOr<std::optional<int64_t>> PutIfModRevisions(
      absl::string_view key, absl::string_view value, int64_t mod_revision,
      const std::vector<std::pair<std::string, int64_t>>& conditions, int64_t lease = 0);
  // Deletes `key`; whether it existed, and (if `revision`) the store's
  // revision after the delete.
  absl::StatusOr<bool> Delete(absl::string_view key, int64_t* revision = nullptr);
  // Deletes `key` only if its last write was at `mod_revision` (at least 1);
  // whether it did.
  absl::StatusOr<bool> DeleteIfModRevision(absl::string_view key, int64_t mod_revision);

  // Forgets history before `revision` (etcd's compaction): a watch from an
  // older revision then fails with OutOfRange.
  absl::Status Compact(int64_t revision);

  // Watching a prefix: what changed, in revision order, from a revision on.
  struct Event {
    enum class Type { kPut, kDelete };
    Type type;
    KeyValue kv;  // a deletion's holds the key and the deleting revision
  };
  // Watch's callbacks run on its thread of its own, one at a time.
  struct WatchCallbacks {
    // Each batch of events etcd sends, and the revision it is as of.
    std::function<void(std::vector<Event> events, int64_t revision)> on_events;
    // Once, if the watch ends before the Watch is destroyed: OutOfRange
    // when the revision it was to start from was compacted (read again,
    // and watch from the revision read at), Unavailable when the member
    // went away, etcd's status else. Never after the Watch is destroyed.
    std::function<void(absl::Status)> on_end;
  };
  class Watch {
   public:
    virtual ~Watch() = default;  // ends it; no callback runs after
  };
  // Watches every key starting with `prefix` (not empty) from
  // `start_revision` (0: from now) on the member that answered last (the
  // list-then-watch pattern: read with GetPrefix, then watch from its
  // revision + 1). InvalidArgument for an empty prefix or a negative
  // revision. The watch's own errors come through `on_end`.
  absl::StatusOr<std::unique_ptr<Watch>> WatchPrefix(absl::string_view prefix,
                                                     int64_t start_revision,
                                                     WatchCallbacks callbacks);

  // A lease of `ttl` (whole seconds, at least 1; etcd may raise a shorter one
  // to its minimum). Keys attached to it are deleted when it expires.
  absl::StatusOr<int64_t> GrantLease(absl::Duration ttl);
  // Renews the lease; returns its TTL from now. NotFound once it expired.
  absl::StatusOr<absl::Duration> KeepAlive(int64_t lease);
  // Ends the lease now, deleting its keys. NotFound if it already ended.
  absl::Status RevokeLease(int64_t lease);

 private:
  struct Member {
    std::string endpoint;
    std::unique_ptr<etcdserverpb::KV::Stub> kv;
    std::unique_ptr<etcdserverpb::Lease::Stub> lease;
    std::unique_ptr<etcdserverpb::Watch::Stub> watch;
  };
  class StreamWatch;
  explicit EtcdClient(const Options& options, std::vector<Member> members)
      : options_(options), members_(std::move(members)) {}

  // Runs `call` on the member that answered last, then on the others in turn
  // while they are unreachable; the status names the endpoint.
  absl::Status OnSomeMember(const std::function<grpc::Status(Member&, grpc::ClientContext&)>& call);
  absl::StatusOr<bool> PutIf(etcdserverpb::Compare compare, absl::string_view key,
                             absl::string_view value, int64_t lease);
  absl::StatusOr<std::optional<int64_t>> Txn(etcdserverpb::TxnRequest& request);

  const Options options_;
  std::vector<Member> members_;
  std::atomic<size_t> current_{0};  // the member that answered last
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_ETCD_CLIENT_H_
