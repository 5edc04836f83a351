#include "server/tls_files.h"

#include <arpa/inet.h>
#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>
#include <openssl/x509v3.h>
#include <sys/stat.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "base/status_macros.h"

namespace ccbeta {
namespace {

constexpr off_t kMaxPemBytes = off_t{1} << 20;

absl::Status Bad(absl::string_view flag, absl::string_view why) {
  return absl::InvalidArgumentError(absl::StrCat(flag, ": ", why));
}

// "Dec 25 10:00:00 2026 GMT".
std::string TimeText(const ASN1_TIME* time) {
  BIO* bio = BIO_new(BIO_s_mem());
  ASN1_TIME_print(bio, time);
  char* data = nullptr;
  const long size = BIO_get_mem_data(bio, &data);
  std::string text(data, static_cast<size_t>(size > 0 ? size : 0));
  BIO_free(bio);
  return text;
}

// Every certificate of `pem`, in order (text around the blocks skipped).
STACK_OF(X509) * Certificates(const std::string& pem) {
  STACK_OF(X509)* out = sk_X509_new_null();
  BIO* bio = BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size()));
  while (X509* cert = PEM_read_bio_X509(bio, nullptr, nullptr, nullptr)) sk_X509_push(out, cert);
  ERR_clear_error();  // (the end of the file reads as an error)
  BIO_free(bio);
  return out;
}

// Why `leaf` is outside its validity period now; empty if it is not.
std::string OutOfDate(X509* leaf) {
  if (X509_cmp_current_time(X509_get0_notBefore(leaf)) > 0) {
    return absl::StrCat("the certificate is not valid before ",
                        TimeText(X509_get0_notBefore(leaf)));
  }
  if (X509_cmp_current_time(X509_get0_notAfter(leaf)) < 0) {
    return absl::StrCat("the certificate expired on ", TimeText(X509_get0_notAfter(leaf)));
  }
  return "";
}

}  // namespace

absl::StatusOr<std::string> ReadPem(absl::string_view flag, const std::string& path) {
  struct stat st;
  if (stat(path.c_str(), &st) != 0) {
    return Bad(flag, absl::StrCat("cannot read ", path, ": ", std::strerror(errno)));
  }
  if (!S_ISREG(st.st_mode)) return Bad(flag, absl::StrCat(path, " is not a file"));
  if (st.st_size == 0) return Bad(flag, absl::StrCat(path, " is empty"));
  if (st.st_size > kMaxPemBytes) {
    return Bad(flag, absl::StrCat(path, " holds ", st.st_size, " bytes: more than a PEM file's ",
                                  kMaxPemBytes));
  }
  std::ifstream in(path, std::ios::binary);
  std::stringstream contents;
  contents << in.rdbuf();
  if (!in) return Bad(flag, absl::StrCat("cannot read ", path));
  return contents.str();
}

std::string KeyFileWarning(absl::string_view flag, const std::string& path) {
  struct stat st;
  if (path.empty() || stat(path.c_str(), &st) != 0 || (st.st_mode & S_IROTH) == 0) return "";
  return absl::StrCat(flag, " ", path, " can be read by every user: chmod 600 (or 640) it");
}

absl::Status CheckCertificatePem(absl::string_view flag, const std::string& pem) {
  BIO* bio = BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size()));
  X509* cert = PEM_read_bio_X509(bio, nullptr, nullptr, nullptr);
  ERR_clear_error();
  BIO_free(bio);
  if (cert == nullptr) return Bad(flag, "not a PEM certificate");
  const std::string why = OutOfDate(cert);
  X509_free(cert);
  return why.empty() ? absl::OkStatus() : Bad(flag, why);
}

absl::Status CheckKeyPem(absl::string_view flag, const std::string& key_pem,
                         absl::string_view cert_flag, const std::string& cert_pem) {
  BIO* bio = BIO_new_mem_buf(key_pem.data(), static_cast<int>(key_pem.size()));
  EVP_PKEY* key = PEM_read_bio_PrivateKey(bio, nullptr, nullptr, nullptr);
  BIO_free(bio);
  BIO* cert_bio = BIO_new_mem_buf(cert_pem.data(), static_cast<int>(cert_pem.size()));
  X509* cert = PEM_read_bio_X509(cert_bio, nullptr, nullptr, nullptr);
  BIO_free(cert_bio);
  ERR_clear_error();
  absl::Status status;
  if (key == nullptr) {
    status = Bad(flag, "not a PEM private key (or one with a passphrase)");
  } else if (cert != nullptr && X509_check_private_key(cert, key) != 1) {
    status = Bad(flag, absl::StrCat("the key does not belong to the ", cert_flag, " certificate"));
  }
  ERR_clear_error();
  X509_free(cert);
  EVP_PKEY_free(key);
  return status;
}

absl::Status CheckPeerCertificate(absl::string_view cert_flag, const std::string& cert_pem,
                                  absl::string_view ca_flag, const std::string& ca_pem,
                                  const std::string& host) {
  STACK_OF(X509)* chain = Certificates(cert_pem);
  STACK_OF(X509)* cas = Certificates(ca_pem);
  X509* leaf = sk_X509_num(chain) > 0 ? sk_X509_shift(chain) : nullptr;
  X509_STORE* store = X509_STORE_new();
  for (int i = 0; i < sk_X509_num(cas); ++i) X509_STORE_add_cert(store, sk_X509_value(cas, i));
  // A CA file may pin a node's own certificate, as gRPC's check allows.
  X509_STORE_set_flags(store, X509_V_FLAG_PARTIAL_CHAIN);
  std::string why;
  if (leaf == nullptr) why = "not a PEM certificate";
  for (const auto& [purpose, use] : {std::pair{X509_PURPOSE_SSL_SERVER, "a server"},
                                     std::pair{X509_PURPOSE_SSL_CLIENT, "a client"}}) {
    if (!why.empty()) break;
    X509_STORE_CTX* ctx = X509_STORE_CTX_new();
    X509_STORE_CTX_init(ctx, store, leaf, chain);
    X509_STORE_CTX_set_purpose(ctx, purpose);
    if (X509_verify_cert(ctx) != 1) {
      why = absl::StrCat(
          "the other nodes, trusting ", ca_flag, ", would refuse it as ", use,
          "'s certificate: ", X509_verify_cert_error_string(X509_STORE_CTX_get_error(ctx)));
    }
    X509_STORE_CTX_free(ctx);
  }
  if (why.empty()) {
    unsigned char ip[16];
    const bool is_ip =
        inet_pton(AF_INET, host.c_str(), ip) == 1 || inet_pton(AF_INET6, host.c_str(), ip) == 1;
    const bool named = is_ip ? X509_check_ip_asc(leaf, host.c_str(), 0) == 1
                             : X509_check_host(leaf, host.data(), host.size(), 0, nullptr) == 1;
    if (!named) {
      why = absl::StrCat("the certificate does not name ", host,
                         ", this node's --advertise host, which the other nodes dial: they "
                         "would refuse it");
    }
  }
  ERR_clear_error();
  X509_STORE_free(store);
  X509_free(leaf);
  sk_X509_pop_free(chain, X509_free);
  sk_X509_pop_free(cas, X509_free);
  return why.empty() ? absl::OkStatus() : Bad(cert_flag, why);
}

absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> LoadChannelTls(const TlsFiles& files) {
  CCBETA_ASSIGN_OR_RETURN(const grpc::SslCredentialsOptions ssl, ReadChannelTls(files));
  return grpc::SslCredentials(ssl);
}

absl::StatusOr<grpc::SslCredentialsOptions> ReadChannelTls(const TlsFiles& files) {
  if (files.cert.empty() != files.key.empty()) {
    return Bad(absl::StrCat(files.cert_flag, ", ", files.key_flag), "give both or neither");
  }
  if (files.ca.empty()) {
    if (files.cert.empty()) return Bad(files.ca_flag, "is needed");
    return Bad(absl::StrCat(files.cert_flag, ", ", files.key_flag),
               absl::StrCat("need ", files.ca_flag));
  }
  grpc::SslCredentialsOptions ssl;
  CCBETA_ASSIGN_OR_RETURN(ssl.pem_root_certs, ReadPem(files.ca_flag, files.ca));
  CCBETA_RETURN_IF_ERROR(CheckCertificatePem(files.ca_flag, ssl.pem_root_certs));
  if (!files.cert.empty()) {
    CCBETA_ASSIGN_OR_RETURN(ssl.pem_cert_chain, ReadPem(files.cert_flag, files.cert));
    CCBETA_ASSIGN_OR_RETURN(ssl.pem_private_key, ReadPem(files.key_flag, files.key));
    CCBETA_RETURN_IF_ERROR(CheckCertificatePem(files.cert_flag, ssl.pem_cert_chain));
    CCBETA_RETURN_IF_ERROR(
        CheckKeyPem(files.key_flag, ssl.pem_private_key, files.cert_flag, ssl.pem_cert_chain));
  }
  return ssl;
}

}  // namespace ccbeta
