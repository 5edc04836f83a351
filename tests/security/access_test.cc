// The token file parser, token lookup and the rpc-to-role table.

#include "server/access/access.h"

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "gtest/gtest.h"

namespace ccbeta::access {
namespace {

constexpr char kAdmin[] = "admin-token-0123456789abcdef";
constexpr char kRobot[] = "robot-token-0123456789abcdef";
constexpr char kHashed[] = "hashed-token-0123456789";
// printf %s hashed-token-0123456789 | sha256sum
constexpr char kHashedSha256[] = "b22fd458dbe2426bebe59cfafe4c46e013df3efd439e4d91cda767ac3052ddd0";

TEST(TokenTableTest, ParsesRolesPrefixesHashesAndComments) {
  const std::string file = std::string("# a comment\n\n") + kAdmin + " admin\n" + "  " + kRobot +
                           "\twrite   robot.  \r\n" + "sha256:" + kHashedSha256 + " read\n";
  absl::StatusOr<TokenTable> table = TokenTable::Parse(file);
  ASSERT_TRUE(table.ok()) << table.status();
  EXPECT_EQ(table->size(), 3u);
  const Grant* admin = table->Find(kAdmin);
  ASSERT_NE(admin, nullptr);
  EXPECT_EQ(admin->role, Role::kAdmin);
  EXPECT_EQ(admin->prefix, "");
  const Grant* robot = table->Find(kRobot);
  ASSERT_NE(robot, nullptr);
  EXPECT_EQ(robot->role, Role::kWrite);
  EXPECT_EQ(robot->prefix, "robot.");
  EXPECT_TRUE(robot->Covers("robot.q"));
  EXPECT_FALSE(robot->Covers("robo"));
  EXPECT_FALSE(robot->Covers("other.q"));
  EXPECT_EQ(table->Find("robot-token-0123456789abcde"), nullptr);  // one short
  EXPECT_EQ(table->Find(""), nullptr);
  const Grant* hashed = table->Find(kHashed);
  ASSERT_NE(hashed, nullptr);
  EXPECT_EQ(hashed->role, Role::kRead);
}

TEST(TokenTableTest, BadLinesAreRefusedNamingTheLineButNeverTheToken) {
  const std::string secret = "s3cret-s3cret-s3cret";
  const struct {
    std::string file;
    std::string expect;
  } cases[] = {
      {secret + "\n", "line 1: expected TOKEN ROLE [TABLE-PREFIX], found 1 field"},
      {"\n" + secret + " write robot. extra\n", "line 2: expected TOKEN ROLE"},
      {secret + " owner\n", "line 1: the second field (5 characters) is not a role"},
      {"0123456789abcdef " + secret + "\n",
       "line 1: the second field (20 characters) is not a role"},
      {"short read\n", "line 1: a token must be 16 to 256 characters long"},
      {std::string(257, 'x') + " read\n", "a token must be 16 to 256"},
      {"s3cret\x01s3cret-s3cret read\n", "printable ASCII"},
      {secret + " read Robot.\n", "line 1: the table prefix is not the start of a table name"},
      {secret + " read robot'--\n", "the table prefix is not the start"},
      {"sha256:abc read\n", "64 hex digits"},
      {"sha256:" + std::string(64, 'g') + " read\n", "not hex"},
      {secret + " read\n# again:\n" + secret + " admin\n", "line 3: the same token as line 1"},
      {std::string(kHashed) + " read\nsha256:" + kHashedSha256 + " admin\n",
       "line 2: the same token as line 1"},
  };
  for (const auto& c : cases) {
    absl::StatusOr<TokenTable> table = TokenTable::Parse(c.file);
    ASSERT_FALSE(table.ok()) << c.file;
    EXPECT_EQ(table.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(table.status().message().find(c.expect), std::string::npos) << table.status();
    EXPECT_EQ(table.status().message().find("s3cret"), std::string::npos) << table.status();
  }
}

// Issue 17, finding 12: a prefix was a plain string prefix, so a token
// for robot1 reached robot10's tables. Now it matches at a name boundary,
// unless it ends in '*'.
TEST(GrantTest, APrefixMatchesAtANameBoundary) {
  const Grant robot1{Role::kWrite, "robot1"};
  for (const char* yes : {"robot1", "robot1.q", "robot1_q", "robot1-q", "robot1.a.b"}) {
    EXPECT_TRUE(robot1.Covers(yes)) << yes;
  }
  for (const char* no : {"robot10", "robot10.q", "robot", "robot1x", "other"}) {
    EXPECT_FALSE(robot1.Covers(no)) << no;
  }
  const Grant dotted{Role::kWrite, "robot1."};
  EXPECT_TRUE(dotted.Covers("robot1.q"));
  EXPECT_FALSE(dotted.Covers("robot1"));
  EXPECT_FALSE(dotted.Covers("robot10.q"));
  const Grant star{Role::kRead, "robot*"};
  for (const char* yes : {"robot", "robot1", "robot10.q"}) EXPECT_TRUE(star.Covers(yes)) << yes;
  EXPECT_FALSE(star.Covers("robo"));
  // A '*' prefix parses; one with '/' (no table name has it) is refused.
  EXPECT_TRUE(TokenTable::Parse(std::string(kRobot) + " read robot*\n").ok());
  EXPECT_EQ(TokenTable::Parse(std::string(kRobot) + " read robot1/\n").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(TokenTableTest, AnEmptyFileHasNoTokens) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse("# nobody yet\n");
  ASSERT_TRUE(table.ok());
  EXPECT_EQ(table->size(), 0u);
}

TEST(TokenTableTest, LoadRefusesFilesOtherUsersCanRead) {
  const std::filesystem::path path =
      std::filesystem::path(::testing::TempDir()) / ("tokens_" + std::to_string(::getpid()));
  std::ofstream(path) << kAdmin << " admin\n";
  ASSERT_EQ(chmod(path.c_str(), 0644), 0);
  absl::StatusOr<TokenTable> table = TokenTable::Load(path.string());
  EXPECT_EQ(table.status().code(), absl::StatusCode::kFailedPrecondition) << table.status();
  EXPECT_NE(table.status().message().find("chmod 600"), std::string::npos);
  ASSERT_EQ(chmod(path.c_str(), 0640), 0);
  table = TokenTable::Load(path.string());
  ASSERT_TRUE(table.ok()) << table.status();
  EXPECT_NE(table->Find(kAdmin), nullptr);
  std::filesystem::remove(path);
  EXPECT_EQ(TokenTable::Load(path.string()).status().code(), absl::StatusCode::kNotFound);
}

TEST(AccessPolicyTest, AuthenticateWantsABearerTokenItKnows) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse(std::string(kRobot) + " write robot.\n");
  ASSERT_TRUE(table.ok());
  const AccessPolicy policy(*std::move(table));
  EXPECT_EQ(policy.Authenticate("").status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(policy.Authenticate(kRobot).status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(policy.Authenticate("Basic abc").status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(policy.Authenticate("Bearer nope-nope-nope-nope").status().code(),
            absl::StatusCode::kUnauthenticated);
  absl::StatusOr<const Grant*> grant = policy.Authenticate(std::string("bearer ") + kRobot);
  ASSERT_TRUE(grant.ok()) << grant.status();
  EXPECT_EQ((*grant)->prefix, "robot.");

  const AccessPolicy open;
  absl::StatusOr<const Grant*> everything = open.Authenticate("");
  ASSERT_TRUE(everything.ok());
  EXPECT_EQ((*everything)->role, Role::kAdmin);
}

TEST(AccessPolicyTest, AuthorizeChecksRoleThenPrefix) {
  const Grant read{Role::kRead, ""}, robot_admin{Role::kAdmin, "robot."};
  EXPECT_TRUE(AccessPolicy::Authorize(read, Rpc::kLookup, "other.q").ok());
  absl::Status s = AccessPolicy::Authorize(read, Rpc::kCreateTable, "robot.q");
  EXPECT_EQ(s.code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(s.message(), "CreateTable needs the write role; this token has the read role");
  EXPECT_TRUE(AccessPolicy::Authorize(robot_admin, Rpc::kDeleteTable, "robot.q").ok());
  s = AccessPolicy::Authorize(robot_admin, Rpc::kDeleteTable, "other.q");
  EXPECT_EQ(s.code(), absl::StatusCode::kPermissionDenied);
  EXPECT_NE(s.message().find("\"robot.*\""), std::string::npos) << s.message();
  EXPECT_EQ(AccessPolicy::Authorize(robot_admin, Rpc::kBackup, "").code(),
            absl::StatusCode::kPermissionDenied);
  EXPECT_TRUE(AccessPolicy::Authorize(robot_admin, Rpc::kSync, "").ok());
  EXPECT_TRUE(AccessPolicy::Authorize(robot_admin, Rpc::kListTables, "").ok());
}

}  // namespace
}  // namespace ccbeta::access
