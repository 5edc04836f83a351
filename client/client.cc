#include "client/client.h"

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/client_interceptor.h>

#include <algorithm>
#include <chrono>
#include <climits>
#include <cstdint>
#include <fstream>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/time/clock.h"
#include "base/backoff.h"
#include "base/version.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace ccbeta {
namespace {

absl::Status FromGrpc(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

// The same, with the moved trailer (ccbeta.proto, "Clusters") as a payload.
absl::Status FromGrpc(const grpc::Status& status, const grpc::ClientContext& context) {
  absl::Status s = FromGrpc(status);
  if (s.ok()) return s;
  const auto& trailers = context.GetServerTrailingMetadata();
  if (auto it = trailers.find("ccbeta-moved-bin"); it != trailers.end()) {
    v1::TableLocation where;
    if (where.ParseFromArray(it->second.data(), static_cast<int>(it->second.size()))) {
      s.SetPayload(kMovedPayload, absl::Cord(where.SerializeAsString()));
    }
  }
  return s;
}

// An infinite timeout is no deadline (gRPC takes time_point::max() as none).
std::chrono::system_clock::time_point Deadline(absl::Duration timeout) {
  if (timeout == absl::InfiniteDuration()) return std::chrono::system_clock::time_point::max();
  return std::chrono::system_clock::now() +
         std::chrono::microseconds(absl::ToInt64Microseconds(timeout));
}

// A batch's per-key results, as the server sent them.
void CopyPerKey(const v1::BatchResult& br, UpdateStream::Result* r) {
  r->estimates.assign(br.estimates().begin(), br.estimates().end());
  r->betas.assign(br.betas().begin(), br.betas().end());
  r->ccs.assign(br.ccs().begin(), br.ccs().end());
  r->counts.assign(br.counts().begin(), br.counts().end());
}

}  // namespace

// --- Client ---

namespace {

// Adds the bearer token to every call's metadata: one place for every stub
// on the channel (unary calls, Update streams, health). gRPC's own call
// credentials would refuse the plaintext loopback channels tokens may use.
class TokenInterceptor final : public grpc::experimental::Interceptor {
 public:
  explicit TokenInterceptor(const std::string* header) : header_(header) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(
            grpc::experimental::InterceptionHookPoints::PRE_SEND_INITIAL_METADATA)) {
      methods->GetSendInitialMetadata()->insert({"authorization", *header_});
    }
    methods->Proceed();
  }

 private:
  const std::string* header_;
};

class TokenInterceptorFactory final : public grpc::experimental::ClientInterceptorFactoryInterface {
 public:
  explicit TokenInterceptorFactory(const std::string& token)
      : header_(absl::StrCat("Bearer ", token)) {}
  grpc::experimental::Interceptor* CreateClientInterceptor(
      grpc::experimental::ClientRpcInfo*) override {
    return new TokenInterceptor(&header_);
  }

 private:
  const std::string header_;  // lives as long as the channel
};

absl::StatusOr<std::string> ReadWhole(const std::string& path, absl::string_view what) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream contents;
  contents << in.rdbuf();
  if (!in) return absl::InvalidArgumentError(absl::StrCat("cannot read the ", what, " ", path));
  return contents.str();
}

}  // namespace

absl::Status Client::LoadSecurityFiles(const SecurityFiles& files, Options* options) {
  struct Pem {
    const std::string& path;
    std::string* out;
    const char* what;
  };
  for (const Pem& pem : {Pem{files.tls_ca, &options->tls_ca_pem, "--tls_ca file"},
                         Pem{files.tls_cert, &options->tls_cert_pem, "--tls_cert file"},
                         Pem{files.tls_key, &options->tls_key_pem, "--tls_key file"}}) {
    if (pem.path.empty()) continue;
    absl::StatusOr<std::string> contents = ReadWhole(pem.path, pem.what);
    if (!contents.ok()) return contents.status();
    if (!absl::StrContains(*contents, "-----BEGIN ")) {
      return absl::InvalidArgumentError(
          absl::StrCat("the ", pem.what, " ", pem.path, " holds no PEM block"));
    }
    *pem.out = *std::move(contents);
    options->tls = true;
  }
  if (files.tls_cert.empty() != files.tls_key.empty()) {
    return absl::InvalidArgumentError("--tls_cert and --tls_key go together");
  }
  if (!files.token_file.empty()) {
    absl::StatusOr<std::string> contents = ReadWhole(files.token_file, "token file");
    if (!contents.ok()) return contents.status();
    const std::string first(
        absl::StripAsciiWhitespace(absl::string_view(*contents).substr(0, contents->find('\n'))));
    if (first.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("the token file ", files.token_file, " is empty"));
    }
    options->token = first;
  }
  return absl::OkStatus();
}

namespace {

// A channel to `target` with `options`' backoffs, TLS and token.
std::shared_ptr<grpc::Channel> OpenChannel(const std::string& target,
                                           const Client::Options& options) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(-1);
  // The server's logs and channelz name the client and its version.
  args.SetUserAgentPrefix(absl::StrCat("ccbeta-cpp/", Version()));
  auto ms = [](absl::Duration d) {
    return static_cast<int>(std::clamp<int64_t>(absl::ToInt64Milliseconds(d), 0, INT_MAX));
  };
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, ms(options.min_reconnect_backoff));
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, ms(options.max_reconnect_backoff));
  // Not a backoff: gRPC's minimum time for one connection attempt (see
  // Options::connect_timeout).
  args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, ms(options.connect_timeout));
  if (options.keepalive_time > absl::ZeroDuration()) {
    args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, std::max(ms(options.keepalive_time), 1000));
    args.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, std::max(ms(options.keepalive_timeout), 1));
    // A stream waiting for replies sends nothing: pings go on regardless.
    args.SetInt(GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA, 0);
  }
  std::shared_ptr<grpc::ChannelCredentials> credentials = grpc::InsecureChannelCredentials();
  if (options.tls || !options.tls_ca_pem.empty() || !options.tls_cert_pem.empty()) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = options.tls_ca_pem;
    ssl.pem_cert_chain = options.tls_cert_pem;
    ssl.pem_private_key = options.tls_key_pem;
    credentials = grpc::SslCredentials(ssl);
    if (!options.tls_server_name.empty()) {
      args.SetSslTargetNameOverride(options.tls_server_name);
    }
  }
  std::vector<std::unique_ptr<grpc::experimental::ClientInterceptorFactoryInterface>> interceptors;
  if (!options.token.empty()) {
    interceptors.push_back(std::make_unique<TokenInterceptorFactory>(options.token));
  }
  return grpc::experimental::CreateCustomChannelWithInterceptors(target, credentials, args,
                                                                 std::move(interceptors));
}

}  // namespace

std::unique_ptr<Client> Client::Connect(const std::string& target, const Options& options) {
  std::unique_ptr<Client> client = Connect(OpenChannel(target, options), options);
  client->open_ = [options](const std::string& other) { return OpenChannel(other, options); };
  absl::MutexLock lock(&client->stubs_mu_);
  client->known_.push_back(target);
  for (const std::string& seed : options.seeds) {
    if (std::find(client->known_.begin(), client->known_.end(), seed) == client->known_.end()) {
      client->known_.push_back(seed);
    }
  }
  return client;
}

std::unique_ptr<Client> Client::Connect(std::shared_ptr<grpc::Channel> channel,
                                        const Options& options) {
  auto client = std::make_unique<Client>(v1::Estimators::NewStub(channel), options);
  client->channel_ = std::move(channel);
  return client;
}

absl::StatusOr<std::string> Client::Health() {
  if (channel_ == nullptr) return absl::FailedPreconditionError("this client has no channel");
  auto stub = grpc::health::v1::Health::NewStub(channel_);
  grpc::ClientContext context;
  context.set_deadline(Deadline(options_.timeout));
  grpc::health::v1::HealthCheckResponse response;
  const grpc::Status status =
      stub->Check(&context, grpc::health::v1::HealthCheckRequest(), &response);
  if (!status.ok()) return FromGrpc(status);
  return grpc::health::v1::HealthCheckResponse::ServingStatus_Name(response.status());
}

absl::Status WaitUntilServing(const std::string& target, absl::Duration timeout,
                              Client::Options options, const std::function<bool()>& give_up) {
  options.timeout = absl::Milliseconds(200);
  const absl::Time end = absl::Now() + timeout;
  absl::Status last = absl::DeadlineExceededError("no try made");
  while (absl::Now() < end) {
    last = Client::Connect(target, options)->ListTables().status();
    if (last.ok()) return last;
    if (give_up && give_up()) {
      return absl::AbortedError(absl::StrCat(target, " gave up waiting: ", last.message()));
    }
    absl::SleepFor(absl::Milliseconds(10));
  }
  return absl::DeadlineExceededError(absl::StrCat(target, " did not answer within ",
                                                  absl::FormatDuration(timeout), ": ",
                                                  last.message()));
}

Client::Client(std::shared_ptr<v1::Estimators::StubInterface> stub, const Options& options)
    : stub_(std::move(stub)), options_(options) {}

template <class Request, class Response>
absl::StatusOr<Response> Client::Unary(grpc::Status (v1::Estimators::StubInterface::*method)(
                                           grpc::ClientContext*, const Request&, Response*),
                                       const Request& request, Elsewhere elsewhere,
                                       const std::string& table) const {
  Response response;
  auto once = [&](v1::Estimators::StubInterface* stub) {
    grpc::ClientContext context;
    context.set_deadline(Deadline(options_.timeout));
    return FromGrpc((stub->*method)(&context, request, &response), context);
  };
  absl::Status s = Reach(once, elsewhere, table);
  if (!s.ok()) return s;
  return response;
}

absl::Status Client::Reach(const std::function<absl::Status(v1::Estimators::StubInterface*)>& once,
                           Elsewhere elsewhere, const std::string& table,
                           const std::function<bool()>& again) const {
  absl::Status s = Follow(once);
  auto may = [&] { return !again || again(); };
  if (!s.ok() && elsewhere != Elsewhere::kNowhere && may() && Unanswered(s)) {
    v1::Estimators::StubInterface* there =
        elsewhere == Elsewhere::kAnyNode ? AnyOther() : Relocate(table);
    if (there != nullptr) s = Follow(once, there);
  }
  if (elsewhere == Elsewhere::kWhereTheTableIs && may()) s = WhileBetweenPrimaries(s, table, once);
  return s;
}

absl::Status Client::WhileBetweenPrimaries(
    absl::Status status, const std::string& table,
    const std::function<absl::Status(v1::Estimators::StubInterface* stub)>& call) const {
  const absl::Time give_up = absl::Now() + options_.timeout;
  Backoff backoff(absl::Milliseconds(50), absl::Milliseconds(500));
  while (open_ && absl::IsUnavailable(status) && absl::Now() + backoff.current() < give_up) {
    // (The moved trailer with no address: no node serves the table now.)
    std::optional<v1::TableLocation> moved = MovedTo(status);
    if (!moved.has_value() || !moved->primary_address().empty()) break;
    absl::SleepFor(backoff.Next());
    status = Follow(call, Relocate(table, give_up));
  }
  return status;
}

bool Client::Unanswered(const absl::Status& status) const {
  if (!open_ || MovedTo(status).has_value()) return false;
  {
    absl::MutexLock lock(&stubs_mu_);
    if (known_.size() < 2) return false;  // no other node to ask
  }
  return absl::IsUnavailable(status) || absl::IsDeadlineExceeded(status) ||
         absl::IsCancelled(status);
}

v1::Estimators::StubInterface* Client::AnyOther() const {
  std::vector<std::string> ask;
  {
    absl::MutexLock lock(&stubs_mu_);
    ask.assign(known_.begin() + 1, known_.end());  // (the first is the target)
  }
  const absl::Time end = absl::Now() + options_.timeout;
  for (const std::string& address : ask) {
    const absl::Duration left = end - absl::Now();
    if (left <= absl::ZeroDuration()) break;
    grpc::ClientContext context;
    context.set_deadline(Deadline(std::min(left, absl::Seconds(2))));
    v1::LocateResponse response;
    v1::Estimators::StubInterface* stub = StubFor(address);
    if (stub->Locate(&context, v1::LocateRequest(), &response).ok()) return stub;
  }
  return nullptr;
}

absl::Status Client::Follow(
    const std::function<absl::Status(v1::Estimators::StubInterface* stub)>& call,
    v1::Estimators::StubInterface* from) const {
  v1::Estimators::StubInterface* stub = from != nullptr ? from : stub_.get();
  for (int hops = 0;; ++hops) {
    absl::Status s = call(stub);
    if (s.ok()) return s;
    std::optional<v1::TableLocation> moved = MovedTo(s);
    if (!moved.has_value() || moved->primary_address().empty() || !open_ ||
        !options_.follow_moved || hops == 3) {
      return s;
    }
    stub = StubFor(moved->primary_address());
  }
}

v1::Estimators::StubInterface* Client::StubFor(const std::string& address) const {
  absl::MutexLock lock(&stubs_mu_);
  std::unique_ptr<v1::Estimators::StubInterface>& stub = stubs_[address];
  if (stub == nullptr) stub = v1::Estimators::NewStub(open_(address));
  return stub.get();
}

bool Client::ShouldRelocate(const absl::Status& status, const std::string& table) const {
  return !table.empty() && Unanswered(status);
}

v1::Estimators::StubInterface* Client::Relocate(const std::string& table,
                                                absl::Time deadline) const {
  std::vector<std::string> ask;
  {
    absl::MutexLock lock(&stubs_mu_);
    ask = known_;
  }
  // (Without a bound, 64 nodes that never answer were 128 s.)
  const absl::Time end = std::min(deadline, absl::Now() + options_.timeout);
  for (const std::string& address : ask) {
    const absl::Duration left = end - absl::Now();
    if (left <= absl::ZeroDuration()) break;
    grpc::ClientContext context;
    context.set_deadline(Deadline(std::min(left, absl::Seconds(2))));
    v1::LocateRequest request;
    request.add_tables(table);
    v1::LocateResponse response;
    if (!StubFor(address)->Locate(&context, request, &response).ok()) continue;
    {
      absl::MutexLock lock(&stubs_mu_);
      for (const v1::ClusterNode& node : response.nodes()) {
        // (Bounded: a node's answer is no reason to keep, or ask, without end.)
        if (!node.address().empty() && node.address().size() <= kMaxKnownAddress &&
            known_.size() < kMaxKnownNodes &&
            std::find(known_.begin(), known_.end(), node.address()) == known_.end()) {
          known_.push_back(node.address());
        }
      }
    }
    if (response.locations_size() == 1 && !response.locations(0).primary_address().empty()) {
      return StubFor(response.locations(0).primary_address());
    }
  }
  return nullptr;
}

absl::StatusOr<v1::TableLocation> Client::MoveTable(const std::string& table,
                                                    const std::string& node) {
  v1::MoveTableRequest request;
  request.set_table(table);
  request.set_node(node);
  return Unary(&v1::Estimators::StubInterface::MoveTable, request, Elsewhere::kWhereTheTableIs,
               table);
}

absl::StatusOr<bool> Client::DrainNode(const std::string& node, bool undo) {
  v1::DrainNodeRequest request;
  request.set_node(node);
  request.set_undo(undo);
  absl::StatusOr<v1::DrainNodeResponse> drained =
      Unary(&v1::Estimators::StubInterface::DrainNode, request, Elsewhere::kAnyNode);
  if (!drained.ok()) return drained.status();
  return drained->was_draining();
}

std::vector<std::string> Client::KnownNodes() const {
  absl::MutexLock lock(&stubs_mu_);
  return known_;
}

std::optional<v1::TableLocation> MovedTo(const absl::Status& status) {
  absl::optional<absl::Cord> payload = status.GetPayload(kMovedPayload);
  if (!payload.has_value()) return std::nullopt;
  v1::TableLocation where;
  if (!where.ParseFromString(std::string(*payload))) return std::nullopt;
  return where;
}

absl::StatusOr<v1::LocateResponse> Client::Locate(const std::vector<std::string>& tables) {
  v1::LocateRequest request;
  for (const std::string& t : tables) request.add_tables(t);
  return Unary(&v1::Estimators::StubInterface::Locate, request, Elsewhere::kAnyNode);
}

absl::StatusOr<v1::Table> Client::CreateTable(const v1::Table& table) {
  v1::CreateTableRequest request;
  *request.mutable_table() = table;
  return Unary(&v1::Estimators::StubInterface::CreateTable, request, Elsewhere::kAnyNode);
}

absl::StatusOr<v1::Table> Client::GetTable(const std::string& name) {
  v1::GetTableRequest request;
  request.set_name(name);
  return Unary(&v1::Estimators::StubInterface::GetTable, request, Elsewhere::kWhereTheTableIs,
               name);
}

absl::StatusOr<v1::ServerInfo> Client::GetServerInfo() {
  return Unary(&v1::Estimators::StubInterface::GetServerInfo, v1::GetServerInfoRequest());
}

absl::StatusOr<std::vector<v1::Table>> Client::ListTables() {
  absl::StatusOr<v1::ListTablesResponse> response =
      Unary(&v1::Estimators::StubInterface::ListTables, v1::ListTablesRequest());
  if (!response.ok()) return response.status();
  return std::vector<v1::Table>(response->tables().begin(), response->tables().end());
}

absl::Status Client::DeleteTable(const std::string& name) {
  v1::DeleteTableRequest request;
  request.set_name(name);
  return Unary(&v1::Estimators::StubInterface::DeleteTable, request, Elsewhere::kWhereTheTableIs,
               name)
      .status();
}

absl::StatusOr<v1::Table> Client::ResetTable(const std::string& name) {
  v1::ResetTableRequest request;
  request.set_name(name);
  return Unary(&v1::Estimators::StubInterface::ResetTable, request, Elsewhere::kWhereTheTableIs,
               name);
}

absl::StatusOr<std::vector<v1::Entry>> Client::Lookup(const std::string& table,
                                                      absl::Span<const uint64_t> keys) {
  v1::LookupRequest request;
  request.set_table(table);
  request.mutable_keys()->Add(keys.begin(), keys.end());
  absl::StatusOr<v1::LookupResponse> response =
      Unary(&v1::Estimators::StubInterface::Lookup, request, Elsewhere::kWhereTheTableIs, table);
  if (!response.ok()) return response.status();
  return std::vector<v1::Entry>(response->entries().begin(), response->entries().end());
}

absl::Status Client::Scan(const std::string& table, uint64_t start_key, uint64_t limit,
                          const std::function<void(const v1::ScanResponse&)>& page) {
  v1::ScanRequest request;
  request.set_table(table);
  request.set_start_key(start_key);
  request.set_limit(limit);
  // A refusal comes before any page: made again, it delivers none twice;
  // so does a node that does not answer, unless it sent pages before.
  bool paged = false;
  auto once = [&](v1::Estimators::StubInterface* stub) {
    grpc::ClientContext context;
    context.set_deadline(Deadline(options_.timeout));
    auto reader = stub->Scan(&context, request);
    v1::ScanResponse response;
    while (reader->Read(&response)) {
      paged = true;
      page(response);
    }
    return FromGrpc(reader->Finish(), context);
  };
  return Reach(once, table.empty() ? Elsewhere::kNowhere : Elsewhere::kWhereTheTableIs, table,
               [&paged] { return !paged; });
}

absl::Status Client::Watch(const v1::WatchRequest& request, absl::Duration timeout,
                           const std::function<bool(const v1::WatchResponse&)>& changes) {
  const absl::Time end = absl::Now() + timeout;
  return Follow([&](v1::Estimators::StubInterface* stub) {
    grpc::ClientContext context;
    context.set_deadline(Deadline(end - absl::Now()));
    auto reader = stub->Watch(&context, request);
    v1::WatchResponse response;
    bool stopped = false;
    while (reader->Read(&response)) {
      if (!changes(response)) {
        stopped = true;
        context.TryCancel();
        break;
      }
    }
    const grpc::Status status = reader->Finish();
    if (stopped || status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED) {
      return absl::OkStatus();
    }
    return FromGrpc(status, context);
  });
}

absl::StatusOr<uint64_t> Client::Sync(const std::string& producer_id, const std::string& table) {
  v1::SyncRequest request;
  request.set_producer_id(producer_id);
  request.set_table(table);
  absl::StatusOr<v1::SyncResponse> response = Unary(&v1::Estimators::StubInterface::Sync, request);
  if (!response.ok()) return response.status();
  return response->durable_seq();
}

absl::StatusOr<uint64_t> Client::Backup(const std::string& path) {
  v1::BackupRequest request;
  request.set_path(path);
  absl::StatusOr<v1::BackupResponse> response =
      Unary(&v1::Estimators::StubInterface::Backup, request);
  if (!response.ok()) return response.status();
  return response->bytes();
}

absl::StatusOr<uint64_t> Client::Restore(const std::string& table,
                                         absl::Span<const v1::Entry> entries) {
  v1::RestoreRequest request;
  request.set_table(table);
  request.mutable_entries()->Add(entries.begin(), entries.end());
  absl::StatusOr<v1::RestoreResponse> response =
      Unary(&v1::Estimators::StubInterface::Restore, request, Elsewhere::kWhereTheTableIs, table);
  if (!response.ok()) return response.status();
  return response->restored();
}

// --- UpdateStream ---

namespace {

// Errors at session open that the same request can never get past: the
// stream stops retrying and reports them from Add and Drain.
bool IsFinalOpenError(const absl::Status& status) {
  switch (status.code()) {
    case absl::StatusCode::kPermissionDenied:
    case absl::StatusCode::kUnauthenticated:
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kFailedPrecondition:  // (in a cluster: no table named)
    case absl::StatusCode::kUnimplemented:
      return true;
    default:
      return false;
  }
}

// The limit a message size error names ("... larger than max (N vs.
// LIMIT)"), or 0 when it names none.
size_t NamedSizeLimit(absl::string_view message) {
  const size_t at = message.find(" vs. ");
  if (at == absl::string_view::npos) return 0;
  absl::string_view rest = message.substr(at + 5);
  const size_t end = rest.find(')');
  size_t limit = 0;
  if (end == absl::string_view::npos || !absl::SimpleAtoi(rest.substr(0, end), &limit)) return 0;
  return limit;
}

// Another stream opened `producer` and the server ended ours (`why`).
absl::Status TakenOverError(const std::string& producer, absl::string_view why) {
  return absl::AbortedError(absl::StrCat("another update session took over producer \"",
                                         producer, "\" (", why,
                                         "): one session per producer id"));
}

// A reopened session found seqs applied beyond any this stream sent.
absl::Status UsedWhileAwayError(const std::string& producer, uint64_t last, uint64_t max_seq) {
  return absl::AbortedError(absl::StrCat(
      "another session used producer \"", producer,
      "\" while this stream was disconnected (the server has applied up to seq ", last,
      ", this stream sent up to ", max_seq, "): one session per producer id"));
}

}  // namespace

absl::StatusOr<std::unique_ptr<UpdateStream>> UpdateStream::Open(
    v1::Estimators::StubInterface* stub, const Options& options, ResultCallback on_result) {
  return Open(stub, nullptr, options, std::move(on_result));
}

absl::StatusOr<std::unique_ptr<UpdateStream>> UpdateStream::Open(const Client* client,
                                                                 const Options& options,
                                                                 ResultCallback on_result) {
  return Open(client->stub(), client, options, std::move(on_result));
}

absl::StatusOr<std::unique_ptr<UpdateStream>> UpdateStream::Open(
    v1::Estimators::StubInterface* stub, const Client* client, const Options& options,
    ResultCallback on_result) {
  if (options.producer_id.empty()) {
    return absl::InvalidArgumentError("UpdateStream needs a producer_id");
  }
  if (options.max_batch_updates == 0 || options.max_retained_batches == 0 ||
      options.max_retained_bytes == 0) {
    return absl::InvalidArgumentError(
        "max_batch_updates, max_retained_batches and max_retained_bytes must be > 0");
  }
  std::unique_ptr<UpdateStream> stream(
      new UpdateStream(stub, client, options, std::move(on_result)));
  stream->thread_ = std::thread([s = stream.get()] { s->Run(); });
  return stream;
}

UpdateStream::UpdateStream(v1::Estimators::StubInterface* stub, const Client* client,
                           const Options& options, ResultCallback cb)
    : stub_(stub), client_(client), options_(options), on_result_(std::move(cb)) {}

UpdateStream::~UpdateStream() { Close(); }

size_t UpdateStream::RetainedLocked() const {
  size_t n = unsent_.size();
  for (const Frame& f : sent_) n += f.abandoned ? 0 : 1;
  return n;
}

void UpdateStream::CloseBatchLocked(const std::string& name) {
  const std::string table = name;  // `name` may be a key of the maps erased below
  auto it = open_.find(table);
  if (it == open_.end()) return;
  unsent_.push_back(std::move(it->second));
  open_.erase(it);
  opened_at_.erase(table);
}

absl::Status UpdateStream::AwaitRoomLocked() {
  auto room = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return closed_ || (RetainedLocked() < options_.max_retained_batches &&
                       retained_bytes_ < options_.max_retained_bytes);
  };
  if (options_.block_when_full) mu_.Await(absl::Condition(&room));
  if (closed_) return ClosedErrorLocked();
  if (room()) return absl::OkStatus();
  return absl::ResourceExhaustedError(absl::StrCat(
      "the update stream keeps ", RetainedLocked(), " batches (", retained_bytes_,
      " bytes) that the server has not yet made durable, at its bound (max_retained_batches ",
      options_.max_retained_batches, ", max_retained_bytes ", options_.max_retained_bytes,
      "): the server is behind; try again after the next result"));
}

absl::Status UpdateStream::Add(const std::string& table, uint64_t key, double value) {
  constexpr size_t kPairBytes = sizeof(uint64_t) + sizeof(double);
  absl::MutexLock lock(&mu_);
  if (absl::Status room = AwaitRoomLocked(); !room.ok()) return room;
  auto [it, added] = open_.try_emplace(table);
  if (added) {
    it->second.batch_id = next_batch_id_++;
    it->second.table = table;
    opened_at_[table] = absl::Now();
    retained_bytes_ += table.size();
  }
  retained_bytes_ += kPairBytes;
  it->second.keys.push_back(key);
  it->second.values.push_back(value);
  if (it->second.keys.size() >= options_.max_batch_updates) CloseBatchLocked(table);
  return absl::OkStatus();
}

absl::Status UpdateStream::AddBatch(const std::string& table, absl::Span<const uint64_t> keys,
                                    absl::Span<const double> values) {
  if (keys.size() != values.size()) {
    return absl::InvalidArgumentError("keys and values differ in length");
  }
  absl::MutexLock lock(&mu_);
  if (absl::Status room = AwaitRoomLocked(); !room.ok()) return room;
  CloseBatchLocked(table);
  Frame f;
  f.batch_id = next_batch_id_++;
  f.table = table;
  f.keys.assign(keys.begin(), keys.end());
  f.values.assign(values.begin(), values.end());
  retained_bytes_ += BytesOf(f);
  unsent_.push_back(std::move(f));
  return absl::OkStatus();
}

void UpdateStream::Flush() {
  absl::MutexLock lock(&mu_);
  while (!open_.empty()) CloseBatchLocked(open_.begin()->first);
}

absl::Status UpdateStream::Drain(absl::Duration timeout, bool durable) {
  Flush();
  absl::MutexLock lock(&mu_);
  auto drained = [this, durable]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (closed_) return callbacks_running_ == 0;  // the failures delivered
    if (!open_.empty() || !unsent_.empty() || callbacks_running_ > 0) return false;
    for (const Frame& f : sent_) {
      if (f.abandoned) continue;
      if (!f.delivered || durable) return false;
    }
    return true;
  };
  if (!mu_.AwaitWithTimeout(absl::Condition(&drained), timeout)) {
    return absl::DeadlineExceededError(absl::StrCat(
        "update stream not drained after ", absl::FormatDuration(timeout), " (",
        RetainedLocked(), " batches outstanding, durable seq ", durable_, ")"));
  }
  if (closed_) return ClosedErrorLocked();
  return absl::OkStatus();
}

void UpdateStream::Close() {
  {
    absl::MutexLock lock(&mu_);
    if (closed_ && !thread_.joinable()) return;
    closed_ = true;
    if (context_ != nullptr) context_->TryCancel();
  }
  if (thread_.joinable()) thread_.join();
}

absl::Status UpdateStream::ClosedErrorLocked() const {
  if (!failure_.ok()) return failure_;
  return absl::FailedPreconditionError("the update stream is closed");
}

absl::Status UpdateStream::failure() const {
  absl::MutexLock lock(&mu_);
  return failure_;
}

uint64_t UpdateStream::durable_seq() const {
  absl::MutexLock lock(&mu_);
  return durable_;
}

uint64_t UpdateStream::reconnects() const {
  absl::MutexLock lock(&mu_);
  return reconnects_;
}

size_t UpdateStream::retained_batches() const {
  absl::MutexLock lock(&mu_);
  return RetainedLocked();
}

size_t UpdateStream::retained_bytes() const {
  absl::MutexLock lock(&mu_);
  return retained_bytes_;
}

void UpdateStream::TrimDurableLocked() {
  const uint64_t durable = durable_;
  size_t freed = 0;
  sent_.erase(std::remove_if(sent_.begin(), sent_.end(),
                             [durable, &freed](const Frame& f) {
                               if (f.abandoned || f.awaiting || !f.delivered || f.seq > durable) {
                                 return false;
                               }
                               freed += BytesOf(f);
                               return true;
                             }),
              sent_.end());
  retained_bytes_ -= freed;
}

void UpdateStream::Run() {
  Backoff backoff(options_.initial_backoff, options_.max_backoff);
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      if (closed_) return;
    }
    const absl::Time started = absl::Now();
    Serve();
    absl::Status ended;
    {
      absl::MutexLock lock(&mu_);
      if (closed_) return;
      ++reconnects_;
      ended = last_end_;
      // A connection that lived a while resets the backoff.
      if (absl::Now() - started > absl::Seconds(1)) backoff.Reset();
      auto closed = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return closed_; };
      mu_.AwaitWithTimeout(absl::Condition(&closed), backoff.Next());
    }
    // The node stopped answering: where is the table now? (A failover.)
    if (client_ != nullptr && client_->ShouldRelocate(ended, options_.table)) {
      if (v1::Estimators::StubInterface* there = client_->Relocate(options_.table)) stub_ = there;
    }
  }
}

UpdateStream::Result UpdateStream::ResultOf(const Frame& f) {
  Result r;
  r.batch_id = f.batch_id;
  r.seq = f.seq;
  r.table = f.table;
  r.keys = f.keys;
  return r;
}

void UpdateStream::Deliver(const std::vector<Result>& results) {
  if (results.empty()) return;
  for (const Result& r : results) on_result_(r);
  absl::MutexLock lock(&mu_);
  --callbacks_running_;  // Drain waits for this: results seen, callbacks done
}

std::vector<UpdateStream::Result> UpdateStream::ReconcileLocked(uint64_t last) {
  std::vector<Result> lost;  // applied before a break, results never seen
  for (Frame& f : sent_) {
    f.awaiting = false;
    if (f.seq <= last && !f.delivered) {
      f.delivered = true;
      Result r = ResultOf(f);
      r.result_lost = true;
      lost.push_back(std::move(r));
    }
  }
  // The server expects last + 1 next: everything we hold above it is
  // resent in order (the writer sends held frames whose seq is next_seq_
  // before new ones), then new batches follow.
  uint64_t expected = last + 1;
  for (Frame& f : sent_) {
    if (f.seq > last) f.seq = expected++;
  }
  next_seq_ = last + 1;
  TrimDurableLocked();
  if (!lost.empty()) ++callbacks_running_;
  return lost;
}

UpdateStream::SessionStart UpdateStream::OpenSession(Stream* stream,
                                                     const grpc::ClientContext& context) {
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(options_.producer_id);
  open.mutable_open()->set_ack_when_durable(options_.ack_when_durable);
  open.mutable_open()->set_table(options_.table);
  v1::UpdateResponse response;
  if (!stream->Write(open) || !stream->Read(&response)) {
    // The server ended the call before opening the session: its status
    // says whether trying again can help.
    const absl::Status status = FromGrpc(stream->Finish(), context);
    std::vector<Result> failed;
    {
      absl::MutexLock lock(&mu_);
      context_ = nullptr;
      last_end_ = status;
      if (std::optional<v1::TableLocation> moved = MovedTo(status);
          moved.has_value() && client_ != nullptr && client_->options_.follow_moved) {
        // In a cluster, another node serves the table: the session opens
        // there (while the primary is not live: here again, after a wait).
        if (!moved->primary_address().empty()) {
          stub_ = client_->StubFor(moved->primary_address());
        }
      } else if (IsFinalOpenError(status)) {
        failed = FailLocked(absl::Status(
            status.code(), absl::StrCat("the server refused the update session: ",
                                        status.message())));
      }
    }
    Deliver(failed);
    return SessionStart::kCallEnded;
  }
  if (!response.has_opened()) return SessionStart::kNotOpened;
  const uint64_t last = response.opened().last_applied_seq();
  std::vector<Result> lost;
  SessionStart start = SessionStart::kOpen;
  {
    absl::MutexLock lock(&mu_);
    if (next_seq_ == 0) {
      max_seq_ = last;  // the first open: what came before is the producer's past
    }
    if (last > max_seq_) {
      // The server applied seqs this stream never sent: another session
      // used the producer id while this one was disconnected.
      lost = FailLocked(UsedWhileAwayError(options_.producer_id, last, max_seq_));
      start = SessionStart::kNotOpened;
    } else {
      durable_ = std::max(durable_, response.durable_seq());
      lost = ReconcileLocked(last);
    }
  }
  Deliver(lost);
  return start;
}

void UpdateStream::RenumberAfterRejectLocked(std::deque<Frame>::iterator rejected) {
  // The rejected seq was not consumed: every batch sent after it will be
  // answered with a gap error. Keep placeholders to swallow those replies
  // and send the batches again, renumbered.
  const uint64_t seq = rejected->seq;
  std::vector<Frame> again;
  // The copies sent again count instead of the placeholders.
  retained_bytes_ -= BytesOf(*rejected);
  for (auto it = sent_.erase(rejected); it != sent_.end(); ++it) {
    if (!it->awaiting || it->abandoned) continue;
    Frame copy = *it;
    copy.awaiting = false;
    copy.seq = 0;
    again.push_back(std::move(copy));
    it->abandoned = true;
  }
  unsent_.insert(unsent_.begin(), again.begin(), again.end());
  next_seq_ = seq;
}

bool UpdateStream::TakeReplyLocked(const v1::UpdateResponse& response,
                                   std::vector<Result>* results) {
  if (response.has_result()) {
    auto it =
        std::find_if(sent_.begin(), sent_.end(), [](const Frame& f) { return f.awaiting; });
    if (it == sent_.end()) return false;  // a reply we never asked for
    const v1::BatchResult& br = response.result();
    if (it->abandoned) {
      sent_.erase(it);
    } else if (br.error_code() != 0) {
      Result r = ResultOf(*it);
      r.seq = 0;  // not applied: the seq was not consumed
      r.status = absl::Status(static_cast<absl::StatusCode>(br.error_code()), br.error_message());
      results->push_back(std::move(r));
      RenumberAfterRejectLocked(it);
    } else {
      it->awaiting = false;
      if (!it->delivered) {
        it->delivered = true;
        Result r = ResultOf(*it);
        r.result_lost = br.duplicate();
        CopyPerKey(br, &r);
        results->push_back(std::move(r));
      }
    }
  }
  durable_ = std::max(durable_, response.durable_seq());
  TrimDurableLocked();
  callbacks_running_ += results->empty() ? 0 : 1;
  return true;
}

void UpdateStream::ReadReplies(Stream* stream) {
  v1::UpdateResponse response;
  while (stream->Read(&response)) {
    std::vector<Result> results;
    {
      absl::MutexLock lock(&mu_);
      if (!TakeReplyLocked(response, &results)) {
        // Not the protocol: drop the connection (the writer's next write
        // fails) and start again.
        if (context_ != nullptr) context_->TryCancel();
        break;
      }
    }
    Deliver(results);
  }
  absl::MutexLock lock(&mu_);
  broken_ = true;
}

bool UpdateStream::NextRequestLocked(v1::UpdateRequest* request) {
  const absl::Time now = absl::Now();
  std::vector<std::string> aged;
  for (const auto& [table, at] : opened_at_) {
    if (now - at >= options_.max_batch_delay) aged.push_back(table);
  }
  for (const std::string& t : aged) CloseBatchLocked(t);

  Frame* next = nullptr;
  for (Frame& f : sent_) {
    if (!f.awaiting && !f.abandoned && f.seq == next_seq_) {
      next = &f;
      break;
    }
  }
  if (next == nullptr && !unsent_.empty()) {
    sent_.push_back(std::move(unsent_.front()));
    unsent_.pop_front();
    next = &sent_.back();
    next->seq = next_seq_;
  }
  if (next == nullptr) return false;
  ++next_seq_;
  max_seq_ = std::max(max_seq_, next->seq);
  next->awaiting = true;
  FillBatch(*next, request->mutable_batch());
  return true;
}

void UpdateStream::FillBatch(const Frame& frame, v1::UpdateBatch* batch) {
  batch->set_seq(frame.seq);
  batch->set_table(frame.table);
  batch->mutable_keys()->Add(frame.keys.begin(), frame.keys.end());
  batch->mutable_values()->Add(frame.values.begin(), frame.values.end());
}

void UpdateStream::WriteBatches(Stream* stream) {
  // Resends first (frames held above the server's last applied), then new
  // batches, each numbered as it goes out.
  while (true) {
    v1::UpdateRequest request;
    {
      absl::MutexLock lock(&mu_);
      auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
        if (closed_ || broken_ || !unsent_.empty()) return true;
        for (const Frame& f : sent_) {
          if (!f.awaiting && !f.abandoned && f.seq >= next_seq_) return true;
        }
        return false;
      };
      // Wake at least every max_batch_delay to close batches that aged.
      mu_.AwaitWithTimeout(absl::Condition(&ready), options_.max_batch_delay);
      if (closed_ || broken_) return;
      if (!NextRequestLocked(&request)) continue;
    }
    if (!stream->Write(request)) return;
  }
}

void UpdateStream::Serve() {
  grpc::ClientContext context;
  {
    absl::MutexLock lock(&mu_);
    if (closed_) return;
    context_ = &context;
  }
  std::unique_ptr<Stream> stream = stub_->Update(&context);
  const SessionStart start = OpenSession(stream.get(), context);
  if (start == SessionStart::kCallEnded) return;
  std::thread reader;
  if (start == SessionStart::kOpen) {
    reader = std::thread([&] { ReadReplies(stream.get()); });
    // Returns when the call has ended (a write failed, or the reader saw
    // the end) or the stream was closed (Close cancelled the call): the
    // call is not cancelled here, so that its status is the server's.
    WriteBatches(stream.get());
  } else {
    context.TryCancel();
  }
  if (reader.joinable()) reader.join();
  const absl::Status ended = FromGrpc(stream->Finish(), context);
  std::vector<Result> results;
  {
    absl::MutexLock lock(&mu_);
    context_ = nullptr;
    broken_ = false;
    last_end_ = ended;
    if (start == SessionStart::kOpen && !closed_) results = SessionEndedLocked(ended);
    // Placeholders only swallowed replies of this connection.
    sent_.erase(std::remove_if(sent_.begin(), sent_.end(),
                               [](const Frame& f) { return f.abandoned; }),
                sent_.end());
    for (Frame& f : sent_) f.awaiting = false;
  }
  Deliver(results);
}

std::vector<UpdateStream::Result> UpdateStream::SessionEndedLocked(const absl::Status& ended) {
  if (std::optional<v1::TableLocation> moved = MovedTo(ended);
      moved.has_value() && client_ != nullptr && client_->options_.follow_moved) {
    // Not applied there: the session resumes on the primary (while it is
    // not live, on this node again, which names it once it is), as after
    // any reconnect. Sessions name their table (OpenSession.table), so this
    // node served it when the session opened, or no node did: its seqs are
    // the table's, and the primary holds them (replication ships them).
    if (!moved->primary_address().empty()) stub_ = client_->StubFor(moved->primary_address());
    return {};
  }
  switch (ended.code()) {
    case absl::StatusCode::kAborted:
      // Reconnecting would take the other session's seqs for ours, and
      // each session would take the producer from the other for ever.
      return FailLocked(TakenOverError(options_.producer_id, ended.message()));
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kFailedPrecondition:
    case absl::StatusCode::kPermissionDenied:
    case absl::StatusCode::kUnauthenticated:
      return FailLocked(absl::Status(
          ended.code(), absl::StrCat("the server ended the update session: ", ended.message())));
    case absl::StatusCode::kResourceExhausted:
      break;
    default:
      return {};
  }
  // A message over the size limit ended the session. Sent again it would
  // end every session: the batch is refused instead, its seq unused. The
  // one blamed is the first larger than the limit named, else the largest
  // (not simply the oldest unanswered: a small batch sent before it may be
  // unanswered yet).
  const size_t limit = NamedSizeLimit(ended.message());
  auto blamed = sent_.end();
  size_t largest = 0;
  for (auto it = sent_.begin(); it != sent_.end(); ++it) {
    if (!it->awaiting || it->abandoned) continue;
    v1::UpdateRequest request;
    FillBatch(*it, request.mutable_batch());
    const size_t size = request.ByteSizeLong();
    if (limit != 0 && size > limit) {
      blamed = it;
      break;
    }
    if (size > largest) {
      largest = size;
      blamed = it;
    }
  }
  if (blamed == sent_.end()) return {};
  Result r = ResultOf(*blamed);
  r.seq = 0;  // not applied: the seq was not consumed
  r.status = absl::ResourceExhaustedError(absl::StrCat("a batch of ", blamed->keys.size(),
                                                       " pairs is larger than a message may be (",
                                                       ended.message(), "): send it in parts"));
  retained_bytes_ -= BytesOf(*blamed);
  sent_.erase(blamed);
  ++callbacks_running_;
  return {std::move(r)};
}

std::vector<UpdateStream::Result> UpdateStream::FailLocked(absl::Status failure) {
  failure_ = std::move(failure);
  closed_ = true;
  std::vector<Result> results;
  auto fail = [&results, status = failure_](const Frame& f) {
    if (f.delivered || f.abandoned) return;
    Result r = ResultOf(f);
    r.seq = 0;
    r.status = status;
    results.push_back(std::move(r));
  };
  for (const Frame& f : sent_) fail(f);
  for (const Frame& f : unsent_) fail(f);
  for (const auto& [table, f] : open_) fail(f);
  std::sort(results.begin(), results.end(),
            [](const Result& a, const Result& b) { return a.batch_id < b.batch_id; });
  sent_.clear();
  unsent_.clear();
  open_.clear();
  opened_at_.clear();
  retained_bytes_ = 0;
  if (!results.empty()) ++callbacks_running_;
  return results;
}

// --- LockstepStream ---

absl::StatusOr<std::unique_ptr<LockstepStream>> LockstepStream::Open(Client* client,
                                                                     const Options& options) {
  if (options.producer_id.empty()) {
    return absl::InvalidArgumentError("LockstepStream needs a producer_id");
  }
  if (options.timeout <= absl::ZeroDuration() || options.initial_backoff <= absl::ZeroDuration() ||
      options.max_backoff < options.initial_backoff || options.max_retained_batches == 0 ||
      options.max_retained_bytes == 0) {
    return absl::InvalidArgumentError(
        "LockstepStream needs a positive timeout, 0 < initial_backoff <= max_backoff, and "
        "max_retained_batches and max_retained_bytes > 0");
  }
  return std::unique_ptr<LockstepStream>(new LockstepStream(client, options));
}

LockstepStream::~LockstepStream() { Disconnect(/*cancel=*/true).IgnoreError(); }

absl::Status LockstepStream::Disconnect(bool cancel) {
  if (stream_ == nullptr) return absl::OkStatus();
  // A call that ended by itself keeps the server's status; cancelling it
  // first would turn that into CANCELLED. Finish needs every incoming
  // message read first (a write fails while replies may still be queued).
  if (cancel) {
    context_->TryCancel();
  } else {
    v1::UpdateResponse ignored;
    while (stream_->Read(&ignored)) durable_ = std::max(durable_, ignored.durable_seq());
  }
  const absl::Status status = FromGrpc(stream_->Finish(), *context_);
  stream_.reset();
  context_.reset();
  return status;
}

size_t LockstepStream::BytesOf(const v1::UpdateRequest& request) {
  return static_cast<size_t>(request.batch().keys_size()) * (sizeof(uint64_t) + sizeof(double)) +
         request.batch().table().size();
}

void LockstepStream::Keep(uint64_t seq, v1::UpdateRequest request) {
  kept_bytes_ += BytesOf(request);
  kept_.push_back({seq, std::move(request)});
}

void LockstepStream::Trim() {
  while (!kept_.empty() && kept_.front().seq != 0 && kept_.front().seq <= durable_) {
    kept_bytes_ -= BytesOf(kept_.front().request);
    kept_.pop_front();
  }
}

bool LockstepStream::RoundTrip(const v1::UpdateRequest& request, v1::UpdateResponse* response) {
  if (!stream_->Write(request)) return false;
  while (stream_->Read(response)) {
    durable_ = std::max(durable_, response->durable_seq());
    if (response->kind_case() != v1::UpdateResponse::KIND_NOT_SET) return true;
  }
  return false;
}

absl::StatusOr<uint64_t> LockstepStream::Connect() {
  if (next_seq_ != 0) ++reconnects_;
  context_ = std::make_unique<grpc::ClientContext>();
  stream_ = stub_->Update(context_.get());
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(options_.producer_id);
  open.mutable_open()->set_table(options_.table);
  v1::UpdateResponse response;
  if (!RoundTrip(open, &response) || !response.has_opened()) {
    absl::Status ended = Disconnect(/*cancel=*/false);
    // In a cluster, another node serves the table: the next try opens there.
    if (std::optional<v1::TableLocation> moved = MovedTo(ended);
        moved.has_value() && client_->options_.follow_moved) {
      if (!moved->primary_address().empty()) stub_ = client_->StubFor(moved->primary_address());
      return absl::UnavailableError(ended.message());
    }
    // The server refused the session itself (a bad producer_id, or no
    // table named in a cluster): no retry helps.
    if (absl::IsInvalidArgument(ended) || absl::IsFailedPrecondition(ended)) return ended;
    return absl::UnavailableError(absl::StrCat("cannot open an Update session: ", ended.message()));
  }
  const uint64_t last = response.opened().last_applied_seq();
  if (next_seq_ == 0) max_seq_ = last;  // the first open: the producer's past
  if (last > max_seq_) {
    // Seqs this stream never sent were applied: another session used the
    // producer id while this one was disconnected. Taking them for ours
    // would report as applied batches that never were.
    Disconnect(/*cancel=*/true).IgnoreError();
    failure_ = UsedWhileAwayError(options_.producer_id, last, max_seq_);
    return failure_;
  }
  Trim();
  // Kept batches the server lacks (it restarted before committing them, or
  // they never reached it) go again, in order, numbered on from `last`.
  uint64_t next = last + 1;
  absl::Status rejected;
  for (size_t i = 0; i < kept_.size();) {
    Kept& k = kept_[i];
    if (k.seq != 0 && k.seq <= last) {
      ++i;
      continue;
    }
    k.seq = next;
    k.request.mutable_batch()->set_seq(next);
    max_seq_ = std::max(max_seq_, next);
    const bool answered = RoundTrip(k.request, &response);
    if (!answered || !response.has_result() || response.result().seq() != next) {
      // A call that ended keeps its status (ABORTED says why); one that
      // answered out of turn is cancelled.
      absl::Status ended = Disconnect(/*cancel=*/answered);
      for (size_t j = i; j < kept_.size(); ++j) kept_[j].seq = 0;  // renumbered next time
      if (absl::IsAborted(ended)) {
        failure_ = TakenOverError(options_.producer_id, ended.message());
        return failure_;
      }
      return absl::UnavailableError(absl::StrCat("resending kept batches failed: ",
                                                 ended.message()));
    }
    if (response.result().error_code() != 0) {
      // It can never be applied now (its table was deleted, say): drop it
      // and say so; the seq was not consumed.
      rejected = absl::FailedPreconditionError(absl::StrCat(
          "a batch kept for resending was rejected and dropped: ",
          response.result().error_message()));
      kept_bytes_ -= BytesOf(k.request);
      kept_.erase(kept_.begin() + static_cast<std::ptrdiff_t>(i));
      continue;
    }
    ++next;
    ++i;
    ++resent_;
  }
  next_seq_ = next;
  Trim();
  if (!rejected.ok()) return rejected;
  return last;
}

absl::Status LockstepStream::Wait(absl::Time give_up, Backoff& backoff,
                                   const absl::Status& why) {
  if (absl::Now() + backoff.current() > give_up) {
    return absl::UnavailableError(absl::StrCat("the server stayed unreachable for ",
                                               absl::FormatDuration(options_.timeout), ": ",
                                               why.message()));
  }
  absl::SleepFor(backoff.Next());
  // The node stopped answering: where is the table now? (A failover.)
  if (client_->ShouldRelocate(why, options_.table)) {
    if (v1::Estimators::StubInterface* there = client_->Relocate(options_.table)) stub_ = there;
  }
  return absl::OkStatus();
}

absl::StatusOr<UpdateStream::Result> LockstepStream::Apply(const std::string& table,
                                                           absl::Span<const uint64_t> keys,
                                                           absl::Span<const double> values) {
  if (!failure_.ok()) return failure_;
  if (kept_.size() >= options_.max_retained_batches ||
      kept_bytes_ >= options_.max_retained_bytes) {
    if (absl::Status s = Sync(); !s.ok()) return s;
  }
  UpdateStream::Result result;
  result.batch_id = ++batch_id_;
  result.table = table;
  result.keys.assign(keys.begin(), keys.end());
  v1::UpdateRequest request;
  v1::UpdateBatch* batch = request.mutable_batch();
  batch->set_table(table);
  batch->mutable_keys()->Add(keys.begin(), keys.end());
  batch->mutable_values()->Add(values.begin(), values.end());

  const absl::Time give_up = absl::Now() + options_.timeout;
  Backoff backoff(options_.initial_backoff, options_.max_backoff);
  uint64_t sent_as = 0;  // the seq this batch last went out under
  int moves = 0;         // sessions taken to the table's primary
  while (true) {
    absl::Status why;
    if (stream_ == nullptr) {
      absl::StatusOr<uint64_t> last = Connect();
      if (!last.ok() && !absl::IsUnavailable(last.status())) return last.status();
      if (last.ok() && sent_as != 0 && *last >= sent_as) {
        return RecoverLostResult(sent_as, std::move(request), std::move(result));
      }
      if (!last.ok()) why = last.status();
    }
    if (stream_ != nullptr) {
      sent_as = next_seq_;
      max_seq_ = std::max(max_seq_, sent_as);
      batch->set_seq(sent_as);
      v1::UpdateResponse response;
      if (RoundTrip(request, &response) && response.has_result()) {
        return AcceptResult(response.result(), sent_as, std::move(request), std::move(result));
      }
      why = Disconnect(/*cancel=*/false);
      // In a cluster, another node serves the table: the batch was not
      // applied, and goes there, resumed as after any reconnect (while the
      // primary is not live: after a wait, here again).
      if (std::optional<v1::TableLocation> moved = MovedTo(why);
          moved.has_value() && client_->options_.follow_moved) {
        // Resumed there as after any reconnect (see
        // UpdateStream::SessionEndedLocked).
        if (!moved->primary_address().empty()) {
          stub_ = client_->StubFor(moved->primary_address());
          if (++moves <= 3) continue;
        }
        why = absl::UnavailableError(why.message());
      } else if (absl::IsAborted(why)) {  // superseded: see Apply's comment
        failure_ = TakenOverError(options_.producer_id, why.message());
        return failure_;
      }
      // A batch no retry can fix (too large, malformed).
      if (absl::IsResourceExhausted(why) || absl::IsInvalidArgument(why)) return why;
    }
    if (absl::Status s = Wait(give_up, backoff, why); !s.ok()) {
      // Kept, so that it is applied exactly once, ahead of later batches,
      // when the server is back (numbered then if it never had a seq).
      const uint64_t seq = sent_as != 0 ? sent_as : next_seq_;
      if (seq != 0) next_seq_ = seq + 1;
      Keep(seq, std::move(request));
      return s;
    }
  }
}

absl::StatusOr<UpdateStream::Result> LockstepStream::RecoverLostResult(
    uint64_t seq, v1::UpdateRequest request, UpdateStream::Result result) {
  absl::StatusOr<std::vector<v1::Entry>> entries = client_->Lookup(result.table, result.keys);
  Keep(seq, std::move(request));
  if (!entries.ok()) return entries.status();
  result.seq = seq;
  result.result_lost = true;
  for (const v1::Entry& e : *entries) {
    result.estimates.push_back(e.estimate());
    result.betas.push_back(e.beta());
    result.ccs.push_back(e.cc());
    result.counts.push_back(e.count());
  }
  return result;
}

absl::StatusOr<UpdateStream::Result> LockstepStream::AcceptResult(const v1::BatchResult& br,
                                                                  uint64_t seq,
                                                                  v1::UpdateRequest request,
                                                                  UpdateStream::Result result) {
  if (br.seq() != seq) {
    Disconnect(/*cancel=*/true).IgnoreError();
    return absl::InternalError(
        absl::StrCat("the server answered seq ", br.seq(), " to batch seq ", seq));
  }
  if (br.error_code() != 0) {  // not applied, seq not consumed
    return absl::Status(static_cast<absl::StatusCode>(br.error_code()), br.error_message());
  }
  if (br.duplicate()) {  // only another stream with our producer_id can have applied it
    Disconnect(/*cancel=*/true).IgnoreError();
    failure_ = absl::AbortedError(absl::StrCat("seq ", seq,
                                               " was already applied: another stream uses "
                                               "producer_id \"",
                                               options_.producer_id, "\""));
    return failure_;
  }
  ++next_seq_;
  result.seq = seq;
  CopyPerKey(br, &result);
  Keep(seq, std::move(request));
  Trim();
  return result;
}

absl::Status LockstepStream::Sync() {
  if (!failure_.ok()) return failure_;
  const absl::Time give_up = absl::Now() + options_.timeout;
  Backoff backoff(options_.initial_backoff, options_.max_backoff);
  while (true) {
    absl::Status why;
    if (stream_ == nullptr) {
      absl::StatusOr<uint64_t> last = Connect();
      if (!last.ok() && !absl::IsUnavailable(last.status())) return last.status();
      why = last.status();
    }
    if (stream_ != nullptr) {
      // Asked where the session is (a cluster's node of the table).
      grpc::ClientContext context;
      context.set_deadline(Deadline(client_->options_.timeout));
      v1::SyncRequest request;
      request.set_producer_id(options_.producer_id);
      request.set_table(options_.table);
      v1::SyncResponse response;
      const absl::Status synced = FromGrpc(stub_->Sync(&context, request, &response));
      if (synced.ok()) {
        durable_ = std::max(durable_, response.durable_seq());
        Trim();
        if (kept_.empty()) return absl::OkStatus();
        // Still missing some: the server restarted without them. Reconnect
        // to resend.
        why = absl::UnavailableError("the server restarted");
      } else {
        why = synced;
      }
      Disconnect(/*cancel=*/true).IgnoreError();
    }
    if (absl::Status s = Wait(give_up, backoff, why); !s.ok()) return s;
  }
}

}  // namespace ccbeta
