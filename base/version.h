// This build's version: the project's (CMakeLists.txt) and the git revision
// it was built from, stamped at build time (base/version.cmake). Every
// program prints it for --version, ccbetad reports it to clients
// (GetServerInfo), and the client sends it in its user agent.
//
//   ccbeta::Version()   "0.1.0"
//   ccbeta::Revision()  "3f2a9c1d07be" (with "-dirty" for uncommitted
//                       changes; "unknown" outside a git checkout)
//   ccbeta::VersionLine("ccbetad")  "ccbetad 0.1.0 (git 3f2a9c1d07be)"

#ifndef CCBETA_BASE_VERSION_H_
#define CCBETA_BASE_VERSION_H_

#include <string>

namespace ccbeta {

const char* Version();
const char* Revision();
std::string VersionLine(const std::string& program);

}  // namespace ccbeta

#endif  // CCBETA_BASE_VERSION_H_
