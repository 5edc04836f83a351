#include "server/ccbeta_server.h"

#include <grpcpp/ext/channelz_service_plugin.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>

#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "server/estimator/status_macros.h"

namespace ccbeta {

absl::StatusOr<std::unique_ptr<CcbetaServer>> CcbetaServer::Start(const ServerOptions& options) {
  std::unique_ptr<CcbetaServer> s(new CcbetaServer());
  s->options_ = options;
  store::EstimatorStore::Options store_options;
  store_options.path = options.db;
  store_options.synchronous = options.synchronous;
  CCBETA_ASSIGN_OR_RETURN(s->store_, store::EstimatorStore::Open(store_options));
  s->registry_ = std::make_unique<EstimatorRegistry>(options.limits);
  if (absl::Status loaded = s->store_->LoadInto(*s->registry_); !loaded.ok()) {
    return absl::DataLossError(
        absl::StrCat("cannot load ", options.db, ": ", loaded.message()));
  }
  uint64_t entries = 0;
  const std::vector<TableInfo> tables = s->registry_->ListTables();
  for (const TableInfo& t : tables) entries += t.entries;
  s->startup_summary_ = absl::StrCat(tables.size(), " tables, ", entries, " entries");

  if (!options.metrics_listen.empty()) {
    CCBETA_ASSIGN_OR_RETURN(
        s->metrics_,
        ServerMetrics::Start(options.metrics_listen, s->registry_.get(), options.db,
                             [raw = s.get()]() -> size_t {
                               return raw->service_ ? raw->service_->open_sessions() : 0;
                             }));
  }

  // The listener runs only after a commit that carried producers, that is
  // after updates, which need the service: `service_` is set by then.
  CcbetaServer* raw = s.get();
  store::GroupCommitter::Options committer_options;
  committer_options.interval = options.commit_interval;
  if (ServerMetrics* m = s->metrics_.get()) {
    committer_options.on_commit = [m](const store::GroupCommitter::CommitStats& c) {
      m->OnCommit(c);
    };
  }
  s->committer_ = std::make_unique<store::GroupCommitter>(
      s->registry_.get(), s->store_.get(), committer_options,
      [raw](const std::vector<std::pair<std::string, uint64_t>>& producers) {
        if (raw->service_ != nullptr) raw->service_->OnDurable(producers);
      });

  service::EstimatorsService::Options service_options;
  service_options.db_path = options.db;
  service_options.backup_dir = options.backup_dir;
  if (ServerMetrics* m = s->metrics_.get()) {
    service_options.on_batch = [m](absl::Duration apply, int pairs,
                                   service::EstimatorsService::BatchOutcome outcome) {
      m->OnBatch(apply, pairs, outcome);
    };
  }
  s->service_ = std::make_unique<service::EstimatorsService>(
      s->registry_.get(), s->committer_.get(), service_options);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::channelz::experimental::InitChannelzService();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options.listen, grpc::InsecureServerCredentials(), &s->port_);
  builder.RegisterService(s->service_.get());
  builder.SetMaxReceiveMessageSize(options.max_message_bytes);
  builder.SetMaxSendMessageSize(options.max_message_bytes);
  s->server_ = builder.BuildAndStart();
  if (s->server_ == nullptr) {
    s->committer_->Stop().IgnoreError();
    return absl::UnavailableError(absl::StrCat("cannot listen on ", options.listen));
  }
  if (options.listen.rfind("unix:", 0) == 0) s->port_ = 0;  // gRPC reports 1 for sockets
  if (grpc::HealthCheckServiceInterface* health = s->server_->GetHealthCheckService()) {
    health->SetServingStatus(true);
  }
  return s;
}

CcbetaServer::~CcbetaServer() { Shutdown().IgnoreError(); }

absl::Status CcbetaServer::Shutdown() {
  if (shut_down_ || server_ == nullptr) return absl::OkStatus();
  shut_down_ = true;
  if (grpc::HealthCheckServiceInterface* health = server_->GetHealthCheckService()) {
    health->SetServingStatus(false);
  }
  // No scrape may run into a service being torn down. The hooks stay valid:
  // the counters live until this object goes.
  if (metrics_ != nullptr) metrics_->StopServing();
  service_->BeginShutdown();
  // Commit what the streams applied, so their last durability replies go out
  // before they close.
  auto durable = std::make_shared<absl::Notification>();
  committer_->WhenDurable(committer_->Ticket(), [durable](absl::Status) { durable->Notify(); });
  durable->WaitForNotificationWithTimeout(options_.shutdown_grace);
  service_->CloseSessions();
  const auto deadline = std::chrono::system_clock::now() +
                        std::chrono::milliseconds(absl::ToInt64Milliseconds(options_.shutdown_grace));
  server_->Shutdown(deadline);
  server_->Wait();
  const absl::Status final_commit = committer_->Stop();
  service_.reset();
  committer_.reset();
  store_.reset();
  return final_commit;
}

}  // namespace ccbeta
