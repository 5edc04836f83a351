// The PEM files of ccbetad's TLS (its certificate and key, the CAs it
// trusts for clients, for the other nodes of its cluster and for etcd),
// read and checked by OpenSSL at start-up, so that a bad one is an error
// naming its flag (InvalidArgument) rather than a failed handshake later:
// a file that is not a regular file (a FIFO would block the start, a
// device never end) or is empty or over 1 MiB, a PEM block that does not
// parse, a certificate outside its validity period, a key that is not the
// certificate's, and, in a cluster, a certificate the other nodes would
// refuse.

#ifndef CCBETA_SERVER_TLS_FILES_H_
#define CCBETA_SERVER_TLS_FILES_H_

#include <grpcpp/security/credentials.h>

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace ccbeta {

// The contents of the PEM file `path`, given as `flag`.
absl::StatusOr<std::string> ReadPem(absl::string_view flag, const std::string& path);

// The first certificate of `pem` parses and is valid now (a CA file's too:
// an expired CA verifies nothing).
absl::Status CheckCertificatePem(absl::string_view flag, const std::string& pem);
// Why the private key file `path` is worth a warning (other users may read
// it); empty if it is not, or `path` is empty.
std::string KeyFileWarning(absl::string_view flag, const std::string& path);

// `key_pem` is a private key without a passphrase, of the first
// certificate of `cert_pem` (given as `cert_flag`).
absl::Status CheckKeyPem(absl::string_view flag, const std::string& key_pem,
                         absl::string_view cert_flag, const std::string& cert_pem);

// Whether nodes that trust the CAs of `ca_pem` (`ca_flag`: this node's
// --peer_tls_ca, which its peers share) accept the certificate chain
// `cert_pem` as the server of `host` (what they dial: this node's
// --advertise host, "localhost" for a unix socket) and as a client
// (replication streams it opens), now; InvalidArgument saying why not.
absl::Status CheckPeerCertificate(absl::string_view cert_flag, const std::string& cert_pem,
                                  absl::string_view ca_flag, const std::string& ca_pem,
                                  const std::string& host);

// TLS channel credentials from PEM files: `ca`, the CA the server's
// certificate is checked against, and optionally a client certificate
// `cert` with its `key` (both or neither). InvalidArgument naming the flag
// for a bad file, a key that is not the certificate's, or a certificate
// without `ca`.
struct TlsFiles {
  std::string ca_flag, ca;
  std::string cert_flag, cert;
  std::string key_flag, key;
};
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> LoadChannelTls(const TlsFiles& files);
// The same checks, and the files' contents, read once (for a caller that
// checks them further before it makes the credentials).
absl::StatusOr<grpc::SslCredentialsOptions> ReadChannelTls(const TlsFiles& files);

}  // namespace ccbeta

#endif  // CCBETA_SERVER_TLS_FILES_H_
