// Issue 17's findings, tried as an attacker or a careless operator would,
// each against real ccbetad processes on real files and loopback or unix
// sockets: a second server on a database or an address another one serves,
// and bad configuration (exit code 2, which the unit does not restart).

#include <fcntl.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstddef>
#include <cstdlib>
#include <ctime>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <fstream>
#include <iterator>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "base/version.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/store/sqlite.h"
#include "tests/support/daemon_process.h"
#include "tests/support/scrape.h"
#include "tests/support/table_spec.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;
using testing::DaemonProcess;

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

class HostileInputTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("hostile_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    servers_.clear();
    fs::remove_all(dir_);
  }

  // Starts a ccbetad with `args`, its output in dir_/NAME.log.
  // $CCBETAD, if set, names another ccbetad to try (an older one: each
  // test here fails against the server before issue 17).
  static std::string Binary() {
    const char* other = std::getenv("CCBETAD");
    return other != nullptr && *other != '\0' ? other : CCBETAD_PATH;
  }
  DaemonProcess& Run(const std::string& name, std::vector<std::string> args) {
    servers_.push_back(std::make_unique<DaemonProcess>(Binary(), std::move(args)));
    servers_.back()->set_output((dir_ / (name + ".log")).string());
    EXPECT_TRUE(servers_.back()->Start());
    return *servers_.back();
  }
  // Starts one and waits until it serves on `target`.
  DaemonProcess& Serve(const std::string& name, const std::string& target,
                       std::vector<std::string> args) {
    DaemonProcess& d = Run(name, std::move(args));
    EXPECT_TRUE(d.WaitServing(target, absl::Seconds(30))) << Slurp(dir_ / (name + ".log"));
    return d;
  }
  // Creates table "q" (8 entries) on the server at `target` and applies one
  // update to its key 3 through a lockstep stream of producer "p".
  void ApplyOneUpdate(const std::string& target) {
    auto client = Client::Connect(target, {});
    ASSERT_TRUE(client->CreateTable(testing::Spec("q", {8})).ok());
    LockstepStream::Options so;
    so.producer_id = "p";
    auto stream = LockstepStream::Open(client.get(), so);
    ASSERT_TRUE(stream.ok()) << stream.status();
    const uint64_t key = 3;
    const double value = 0.5;
    ASSERT_TRUE((*stream)->Apply("q", {&key, 1}, {&value, 1}).ok());
  }
  // Runs one that must refuse to start, and returns its exit code (bounded:
  // a server that starts after all is killed after 30 s).
  int Refused(const std::string& name, std::vector<std::string> args) {
    DaemonProcess& d = Run(name, std::move(args));
    const absl::Time end = absl::Now() + absl::Seconds(30);
    while (absl::Now() < end) {
      if (d.Exited()) return exit_code(d);
      absl::SleepFor(absl::Milliseconds(10));
    }
    d.Kill();
    return -1000;
  }
  static int exit_code(DaemonProcess& d) { return d.last_exit_code(); }
  std::string Log(const std::string& name) { return Slurp(dir_ / (name + ".log")); }
  std::string Db(const std::string& name) { return "--db=" + (dir_ / name).string(); }
  std::string Unix(const std::string& name) { return "unix:" + (dir_ / name).string(); }

  fs::path dir_;
  std::vector<std::unique_ptr<DaemonProcess>> servers_;
};

// Finding 3: a second ccbetad on a database another one serves started
// without a word, both acknowledged updates, and one's were lost.
// Issue 19: --version printed "ccbetad" and "Debug build (NDEBUG not
// #defined)". Now the project's version and the git revision it was built
// from, as this test's own build stamped them.
TEST_F(HostileInputTest, VersionIsTheProjectsAndTheGitRevision) {
  DaemonProcess& d = Run("version", {"--version"});
  EXPECT_EQ(d.Wait(), 0);
  EXPECT_EQ(Log("version"), VersionLine("ccbetad") + "\n");
  EXPECT_TRUE(std::regex_match(Log("version"),
                               std::regex("ccbetad [0-9]+\\.[0-9]+\\.[0-9]+ \\(git "
                                          "([0-9a-f]{12}(-dirty)?|unknown)\\)\n")))
      << Log("version");
}

TEST_F(HostileInputTest, ASecondServerOnOneDatabaseIsRefusedNamingTheHolder) {
  DaemonProcess& first = Serve("first", Unix("a"), {"--listen=" + Unix("a"), Db("db")});
  EXPECT_EQ(Refused("second", {"--listen=" + Unix("b"), Db("db")}), 2);
  const std::string log = Log("second");
  EXPECT_NE(log.find((dir_ / "db").string() + " is in use by another process (pid " +
                     std::to_string(first.pid()) + ")"),
            std::string::npos)
      << log;
  // The first serves on, and its database is whole.
  EXPECT_TRUE(Client::Connect(Unix("a"), {})->ListTables().ok());
  // A crashed holder leaves no stale lock: after SIGKILL the next starts.
  first.Kill();
  Serve("third", Unix("c"), {"--listen=" + Unix("c"), Db("db")});
}

// The entry log's outsider: with DB.lock deleted under a running server (a
// cleaner of old files, a careless rm), a second one made a new lock file,
// took it and served the same database; the first then died at its next
// commit (UNIQUE log.id), after acknowledging updates the second overwrote.
// The file itself is claimed too, by its inode, on every name of it.
TEST_F(HostileInputTest, ASecondServerIsRefusedWhenTheLockFileWasDeleted) {
  DaemonProcess& first = Serve("first", Unix("a"), {"--listen=" + Unix("a"), Db("db")});
  ASSERT_TRUE(fs::remove(dir_ / "db.lock"));
  EXPECT_EQ(Refused("second", {"--listen=" + Unix("b"), Db("db")}), 2);
  EXPECT_NE(Log("second").find("is in use by another process, whose lock file was deleted"),
            std::string::npos)
      << Log("second");
  fs::create_symlink(dir_ / "db", dir_ / "db.symlink");
  fs::remove(dir_ / "db.lock");
  EXPECT_EQ(Refused("symlink", {"--listen=" + Unix("c"), Db("db.symlink")}), 2);
  EXPECT_TRUE(Client::Connect(Unix("a"), {})->ListTables().ok());  // the first serves on
  // Released with the holder: the next starts, and takes both again.
  ASSERT_EQ(first.Stop(), 0);
  Serve("third", Unix("d"), {"--listen=" + Unix("d"), Db("db")});
  EXPECT_EQ(Refused("fourth", {"--listen=" + Unix("e"), Db("db")}), 2);
}

// The file's claim could be squatted: it was an abstract unix socket named
// after the database's device and inode, which any local user could bind
// first, and then no ccbetad started on that database. Now it is a lock
// that only a process that may write the file can take: neither the old
// name bound, nor a reader's flock of the file, nor its locks on other
// bytes keep a server from starting.
TEST_F(HostileInputTest, ADatabasesClaimCannotBeSquattedByAnotherProcess) {
  DaemonProcess& first = Serve("first", Unix("a"), {"--listen=" + Unix("a"), Db("db")});
  ASSERT_EQ(first.Stop(), 0);
  struct stat st;
  ASSERT_EQ(::stat((dir_ / "db").c_str(), &st), 0);
  const int squat = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  ASSERT_GE(squat, 0);
  const std::string name = absl::StrCat("ccbeta-db-", st.st_dev, "-", st.st_ino);
  sockaddr_un address = {};
  address.sun_family = AF_UNIX;
  std::memcpy(address.sun_path + 1, name.data(), name.size());
  ASSERT_EQ(::bind(squat, reinterpret_cast<const sockaddr*>(&address),
                   offsetof(sockaddr_un, sun_path) + 1 + name.size()),
            0);
  const int reader = ::open((dir_ / "db").c_str(), O_RDONLY | O_CLOEXEC);
  ASSERT_GE(reader, 0);
  ASSERT_EQ(::flock(reader, LOCK_EX | LOCK_NB), 0);
  struct flock some = {};
  some.l_type = F_RDLCK;
  some.l_whence = SEEK_SET;
  some.l_start = 0;
  some.l_len = 100;  // not the claim's byte
  ASSERT_EQ(::fcntl(reader, F_OFD_SETLK, &some), 0);
  DaemonProcess& second = Serve("second", Unix("b"), {"--listen=" + Unix("b"), Db("db")});
  EXPECT_TRUE(Client::Connect(Unix("b"), {})->ListTables().ok()) << Log("second");
  EXPECT_EQ(second.Stop(), 0) << Log("second");
  // The session 18 outsider, as nobody on a 0644 database: a read lock on
  // the claim's byte itself. A ccbetad holds a write lock there, so this is
  // a reader's: the server starts without the claim and says so.
  some.l_start = (off_t{1} << 30) + 4096;
  some.l_len = 1;
  ASSERT_EQ(::fcntl(reader, F_OFD_SETLK, &some), 0);
  DaemonProcess& third = Serve("third", Unix("c"), {"--listen=" + Unix("c"), Db("db")});
  EXPECT_NE(Log("third").find("holds a read lock on the byte ccbetad claims it by"),
            std::string::npos)
      << Log("third");
  // Its lock file is its owner's alone: no other user can open it to hold
  // a shared flock on it, which kept every server out.
  struct stat lock;
  ASSERT_EQ(::stat((dir_ / "db.lock").c_str(), &lock), 0);
  EXPECT_EQ(lock.st_mode & 0777, 0600u);
  EXPECT_EQ(third.Stop(), 0) << Log("third");
  // One who may (its owner, root) is named for what it is.
  const int shared = ::open((dir_ / "db.lock").c_str(), O_RDONLY | O_CLOEXEC);
  ASSERT_GE(shared, 0);
  ASSERT_EQ(::flock(shared, LOCK_SH | LOCK_NB), 0);
  EXPECT_EQ(Refused("fourth", {"--listen=" + Unix("d"), Db("db")}), 2);
  EXPECT_NE(Log("fourth").find("a process that is not a ccbetad holds a shared lock"),
            std::string::npos)
      << Log("fourth");
  ::close(shared);
  ::close(reader);
  ::close(squat);
}

// Issue 19's outsider: a second ccbetad reached the database through a
// symbolic link (its lock went beside the link) or a hard link (SQLite kept a
// second log), served it beside the first, and half the updates were lost.
TEST_F(HostileInputTest, ASecondServerThroughAnotherNameOfTheDatabaseIsRefused) {
  DaemonProcess& first = Serve("first", Unix("a"), {"--listen=" + Unix("a"), Db("db")});
  fs::create_symlink(dir_ / "db", dir_ / "db.symlink");
  fs::create_directories(dir_ / "sub");
  const std::string holder = "is in use by another process (pid " + std::to_string(first.pid());
  EXPECT_EQ(Refused("symlink", {"--listen=" + Unix("b"), Db("db.symlink")}), 2);
  EXPECT_NE(Log("symlink").find(holder), std::string::npos) << Log("symlink");
  EXPECT_EQ(Refused("dots", {"--listen=" + Unix("c"), "--db=" + (dir_ / "sub/../db").string()}), 2);
  EXPECT_NE(Log("dots").find(holder), std::string::npos) << Log("dots");
  fs::create_hard_link(dir_ / "db", dir_ / "db.hard");
  EXPECT_EQ(Refused("hard", {"--listen=" + Unix("d"), Db("db.hard")}), 2);
  EXPECT_NE(Log("hard").find("has 2 names (hard links)"), std::string::npos) << Log("hard");
  EXPECT_TRUE(Client::Connect(Unix("a"), {})->ListTables().ok());  // the first serves on
  // A link to a database not made yet: the first makes it at the target,
  // and a second on the target's own name meets the same lock.
  fs::create_symlink(dir_ / "later.db", dir_ / "dangling.db");
  DaemonProcess& via_link =
      Serve("dangling", Unix("e"), {"--listen=" + Unix("e"), Db("dangling.db")});
  EXPECT_EQ(Refused("target", {"--listen=" + Unix("f"), Db("later.db")}), 2);
  EXPECT_NE(Log("target").find("is in use by another process (pid " +
                               std::to_string(via_link.pid())),
            std::string::npos)
      << Log("target");
}

// Finding 3: gRPC sets SO_REUSEPORT, so a second ccbetad on a taken port
// started and took half the clients.
TEST_F(HostileInputTest, ASecondServerOnATakenPortIsRefused) {
  DaemonProcess& first = Run("first", {"--listen=127.0.0.1:0", Db("db1")});
  std::smatch port;
  std::string log;
  const absl::Time end = absl::Now() + absl::Seconds(30);
  while (absl::Now() < end && !first.Exited()) {
    log = Log("first");
    if (std::regex_search(log, port, std::regex(R"(\(port (\d+)\))"))) break;
    absl::SleepFor(absl::Milliseconds(20));
  }
  ASSERT_TRUE(port.size() == 2) << log;
  const std::string address = "127.0.0.1:" + port[1].str();
  ASSERT_TRUE(first.WaitServing(address, absl::Seconds(30)));
  EXPECT_EQ(Refused("second", {"--listen=" + address, Db("db2")}), 2);
  EXPECT_NE(Log("second").find("cannot listen on " + address), std::string::npos)
      << Log("second");
  // The database that start made is not left behind; one that was there
  // before is kept.
  for (const char* suffix : {"", "-wal", "-shm", ".lock"}) {
    EXPECT_FALSE(fs::exists(dir_ / (std::string("db2") + suffix))) << suffix;
  }
  std::ofstream(dir_ / "db3").close();  // there before (empty: a new database)
  EXPECT_EQ(Refused("third", {"--listen=" + address, Db("db3")}), 2);
  EXPECT_TRUE(fs::exists(dir_ / "db3"));
}

// gRPC removes a unix socket file before it binds: a second server on the
// same path (another database) took the first's socket over.
TEST_F(HostileInputTest, ASecondServerOnALiveUnixSocketIsRefused) {
  Serve("first", Unix("sock"), {"--listen=" + Unix("sock"), Db("db1")});
  EXPECT_EQ(Refused("second", {"--listen=" + Unix("sock"), Db("db2")}), 2);
  EXPECT_NE(Log("second").find("another server is serving there"), std::string::npos)
      << Log("second");
  EXPECT_FALSE(fs::exists(dir_ / "db2"));  // refused before the database
  EXPECT_TRUE(Client::Connect(Unix("sock"), {})->ListTables().ok());
}

// A stale socket file (its server SIGKILLed) is no reason to refuse.
TEST_F(HostileInputTest, AStaleUnixSocketIsReused) {
  DaemonProcess& first = Serve("first", Unix("sock"), {"--listen=" + Unix("sock"), Db("db")});
  first.Kill();
  ASSERT_TRUE(fs::exists(dir_ / "sock"));
  Serve("second", Unix("sock"), {"--listen=" + Unix("sock"), Db("db")});
}

// --synchronous: the mode SQLite runs with is the one asked for (read back
// from the connection), the first line of the log says which, and in every
// mode a clean stop keeps what was applied.
TEST_F(HostileInputTest, TheSynchronousFlagIsTheModeSqliteRuns) {
  for (const std::string mode : {"off", "normal", "full"}) {
    SCOPED_TRACE(mode);
    const std::string target = Unix(mode + ".sock");
    const std::vector<std::string> args = {"--listen=" + target, Db(mode + ".db"),
                                           "--synchronous=" + mode};
    DaemonProcess& d = Serve(mode, target, args);
    // Announced just after serving starts: waited for, bounded.
    const std::string line = "0 tables, 0 entries, synchronous=" + mode + "\n";
    for (int i = 0; i < 3000 && Log(mode).find(line) == std::string::npos; ++i) {
      absl::SleepFor(absl::Milliseconds(10));
    }
    EXPECT_NE(Log(mode).find(line), std::string::npos) << Log(mode);
    ApplyOneUpdate(target);
    ASSERT_EQ(d.Stop(), 0) << Log(mode);
    Serve(mode + "-again", target, args);
    auto again = Client::Connect(target, {});
    const uint64_t key = 3;
    absl::StatusOr<std::vector<v1::Entry>> e = again->Lookup("q", {&key, 1});
    ASSERT_TRUE(e.ok()) << e.status();
    EXPECT_EQ((*e)[0].count(), 1u);
  }
}

// --commit_interval's bounds (BadConfigurationExitsTwo has the values
// past them) serve, and commit what a stream sends.
TEST_F(HostileInputTest, TheCommitIntervalsBoundsServe) {
  for (const std::string interval : {"100us", "10s"}) {
    const std::string target = Unix("sock-" + interval);
    DaemonProcess& d = Serve(interval, target,
                             {"--listen=" + target, Db("db-" + interval),
                              "--commit_interval=" + interval});
    ApplyOneUpdate(target);
    EXPECT_EQ(d.Stop(), 0) << Log(interval);
  }
}

// Finding 12: a flag typo exited 1, which the unit restarts for ever;
// DEPLOY.md promised 2.
TEST_F(HostileInputTest, BadConfigurationExitsTwo) {
  std::ofstream(dir_ / "empty-tokens") << "# no token yet\n";
  fs::permissions(dir_ / "empty-tokens", fs::perms::owner_read | fs::perms::owner_write);
  const std::vector<std::vector<std::string>> cases = {
      {"--lisen=127.0.0.1:0"},
      {"--max_streams=many"},
      {"--max_streams=0"},
      {"--max_message_bytes=4095"},  // Lookup and Restore bounds need room (issue 17)
      {"--max_tables=0"},
      {"--max_entries_per_table=0"},
      {"--max_producers=0"},
      {"--producer_ttl=-1s"},
      {"--trim_memory_every=-1s"},
      {"--shutdown_grace=-1s"},
      {"--tokens=" + (dir_ / "empty-tokens").string()},
      {"--producer_ttl=a week"},
      {"--synchronous=sometimes"},
      {"--page_size=3000"},    // not a power of two
      {"--page_size=131072"},  // past SQLite's largest
      {"--page_size=256"},
      {"--min_log_records=0"},
      {"--min_log_records=4294967297"},  // past 2^32
      {"--min_log_records=-1"},
      {"--commit_interval=0"},
      {"--commit_interval=99us"},  // an idle committer busied a core (session 17)
      {"--commit_interval=10001ms"},
      {"--commit_interval=inf"},  // streams' updates never durable
      {"--http_listen=127.0.0.1:0,8080s"},
      {"--metrics_listen=localhost:99999"},
      {"--tls_cert=/nonexistent/cert.pem", "--tls_key=/nonexistent/key.pem"},
      {"--tokens=/nonexistent/tokens"},
      {"--backup_dir=/nonexistent/backups"},
      {"--backup_dir=/etc/hostname"},
  };
  int n = 0;
  for (std::vector<std::string> args : cases) {
    args.push_back("--listen=" + Unix("sock"));
    args.push_back(Db("db"));
    const std::string name = "case" + std::to_string(n++);
    EXPECT_EQ(Refused(name, args), 2) << args[0] << ": " << Log(name);
  }
  EXPECT_FALSE(fs::exists(dir_ / "db"));  // every one refused before the database
  // The outsider review: a flag file naming itself (directly, or through
  // another) spun at full CPU for ever; --db= served a temporary database
  // (durable, and gone at the restart); a FIFO or /dev/null as the
  // database exited 1, and /dev/null made /dev/null.lock.
  const std::string self = (dir_ / "self.flags").string();
  const std::string a = (dir_ / "a.flags").string(), b = (dir_ / "b.flags").string();
  std::ofstream(self) << "--max_tables=4\n--flagfile=" << self << "\n";
  std::ofstream(a) << "--flagfile=" << b << "\n";
  std::ofstream(b) << "--max_tables=4\n--flagfile=" << a << "\n";
  EXPECT_EQ(Refused("self", {"--flagfile=" + self, "--listen=" + Unix("sock"), Db("db")}), 2);
  EXPECT_NE(Log("self").find("includes itself"), std::string::npos) << Log("self");
  EXPECT_EQ(Refused("cycle", {"--flagfile=" + a, "--listen=" + Unix("sock"), Db("db")}), 2);
  EXPECT_EQ(Refused("empty-db", {"--listen=" + Unix("sock"), "--db="}), 2);
  ASSERT_EQ(::mkfifo((dir_ / "fifo").c_str(), 0600), 0);
  EXPECT_EQ(Refused("fifo", {"--listen=" + Unix("sock"), Db("fifo")}), 2) << Log("fifo");
  const bool had_lock = fs::exists("/dev/null.lock");
  EXPECT_EQ(Refused("devnull", {"--listen=" + Unix("sock"), "--db=/dev/null"}), 2);
  if (!had_lock) {
    EXPECT_FALSE(fs::exists("/dev/null.lock"));
  }
  EXPECT_FALSE(fs::exists(dir_ / "db"));
  // gRPC served a port it could not parse on a random one, exit 0 later.
  for (const std::string listen : {"127.0.0.1:99999", "127.0.0.1:65536", "127.0.0.1:", "x"}) {
    EXPECT_EQ(Refused("port" + std::to_string(n++), {"--listen=" + listen, Db("db")}), 2)
        << listen;
  }
}

// The outsider review: a database this process may only read (immutable
// here; another user's file, or mode 0444 for a user) was opened read-only
// by SQLite without a word; the first write then stopped the server (exit
// 3, restarted by the unit, stopped again by the next write). Now the
// start is refused, exit 2, naming the file.
TEST_F(HostileInputTest, ADatabaseThatCannotBeWrittenIsRefusedAtStart) {
  DaemonProcess& first = Serve("first", Unix("sock"), {"--listen=" + Unix("sock"), Db("db")});
  ASSERT_EQ(first.Stop(), 0);
  const std::string db = (dir_ / "db").string();
  ASSERT_EQ(std::system(("chattr +i " + db).c_str()), 0) << "chattr +i is needed here";
  const int code = Refused("second", {"--listen=" + Unix("sock"), Db("db")});
  ASSERT_EQ(std::system(("chattr -i " + db).c_str()), 0);
  EXPECT_EQ(code, 2) << Log("second");
  EXPECT_NE(Log("second").find("can only be read"), std::string::npos) << Log("second");
}

// Session 17's outsider: a write-ahead log that is a FIFO, or immutable,
// was found at the first commit only: exit 3, and the same at every
// restart. Now each is refused at start, exit 2, naming the file; so are a
// log linked to a device and an index (-shm) that is a FIFO. The database
// serves again once the file is gone.
TEST_F(HostileInputTest, AWriteAheadLogOrIndexThatCannotBeWrittenIsRefusedAtStart) {
  DaemonProcess& first = Serve("first", Unix("sock"), {"--listen=" + Unix("sock"), Db("db")});
  ASSERT_EQ(first.Stop(), 0);
  const fs::path wal = dir_ / "db-wal", shm = dir_ / "db-shm";
  ASSERT_FALSE(fs::exists(wal));  // a clean stop removes it
  struct Case {
    std::string name;
    std::function<void()> make;
    std::string said;
  };
  auto chattr = [](const std::string& flags, const fs::path& file) {
    std::ofstream(file.string(), std::ios::app).flush();
    ASSERT_EQ(std::system(("chattr " + flags + " " + file.string()).c_str()), 0)
        << "chattr is needed here";
  };
  const std::vector<Case> cases = {
      {"fifo-wal", [&] { ASSERT_EQ(::mkfifo(wal.c_str(), 0600), 0); },
       "db-wal is not a regular file"},
      {"device-wal", [&] { fs::create_symlink("/dev/null", wal); },
       "db-wal is a symbolic link, not a regular file"},
      {"fifo-shm", [&] { ASSERT_EQ(::mkfifo(shm.c_str(), 0600), 0); },
       "db-shm is not a regular file"},
      {"immutable-wal", [&] { chattr("+i", wal); }, "db-wal cannot be opened for writing"},
      // The session 18 outsider: append-only passed a check of write access,
      // and every commit failed (exit 3 at every restart).
      {"append-only-wal", [&] { chattr("+a", wal); }, "db-wal cannot be opened for writing"},
      // ... and another database's log, hard-linked, was read as this one's.
      {"hard-linked-wal",
       [&] {
         std::ofstream((dir_ / "other-wal").string()).flush();
         fs::create_hard_link(dir_ / "other-wal", wal);
       },
       "db-wal has 2 names"},
  };
  fs::create_symlink(dir_ / "db", dir_ / "link");
  for (const Case& c : cases) {
    c.make();
    const int code = Refused(c.name, {"--listen=" + Unix("sock"), Db("db")});
    // Through a link: SQLite names the files after the file linked to.
    const int linked = Refused(c.name + "-link", {"--listen=" + Unix("sock"), Db("link")});
    EXPECT_EQ(linked, 2) << c.name << " through a link: " << Log(c.name + "-link");
    if (c.name == "immutable-wal" || c.name == "append-only-wal") {
      EXPECT_EQ(std::system(("chattr -i -a " + wal.string()).c_str()), 0);
    }
    fs::remove(wal);
    fs::remove(shm);
    fs::remove(dir_ / "other-wal");
    EXPECT_EQ(code, 2) << c.name << ": " << Log(c.name);
    EXPECT_NE(Log(c.name).find(c.said), std::string::npos) << c.name << ": " << Log(c.name);
  }
  DaemonProcess& again = Serve("again", Unix("sock"), {"--listen=" + Unix("sock"), Db("db")});
  EXPECT_EQ(again.Stop(), 0) << Log("again");
}

// The session 18 outsider: a live database moved away and its lock file
// deleted, a second server started on its name made an empty database
// there, and SQLite deleted the write-ahead log beside it, the first
// server's: what that one acknowledged was gone after its crash. Now the
// second is refused (exit 2), the log is left alone, and everything the
// first acknowledged is in the moved file.
TEST_F(HostileInputTest, AServerOnAMovedDatabasesNameLeavesItsLogAlone) {
  DaemonProcess& first = Serve("first", Unix("a"), {"--listen=" + Unix("a"), Db("db")});
  ApplyOneUpdate(Unix("a"));
  ASSERT_TRUE(fs::exists(dir_ / "db-wal"));
  fs::rename(dir_ / "db", dir_ / "moved");
  ASSERT_TRUE(fs::remove(dir_ / "db.lock"));
  EXPECT_EQ(Refused("second", {"--listen=" + Unix("b"), Db("db")}), 2) << Log("second");
  EXPECT_NE(Log("second").find("holds a write-ahead log: another file's"), std::string::npos)
      << Log("second");
  ASSERT_TRUE(fs::exists(dir_ / "db-wal"));
  first.Kill();  // the crash: only what its log holds survives
  fs::remove(dir_ / "db");
  fs::rename(dir_ / "moved", dir_ / "db");
  Serve("third", Unix("c"), {"--listen=" + Unix("c"), Db("db")});
  absl::StatusOr<v1::Table> q = Client::Connect(Unix("c"), {})->GetTable("q");
  ASSERT_TRUE(q.ok()) << q.status() << Log("third");
  EXPECT_EQ(q->total_updates(), 1u);
}

// The entry log's outsider review: a file whose tables were altered (a
// table dropped, the schema version set back) exited 1, an unexpected
// failure, so a unit restarted it for ever; log ids past 2^62 wrapped
// negative. Refused now, exit 2, the file unchanged.
TEST_F(HostileInputTest, AnAlteredDatabaseIsRefusedWithExitTwo) {
  const std::vector<std::string> args = {"--listen=" + Unix("sock"), Db("db")};
  DaemonProcess& first = Serve("first", Unix("sock"), args);
  v1::Table spec;
  spec.set_name("t");
  spec.add_shape(8);
  ASSERT_TRUE(Client::Connect(Unix("sock"), {})->CreateTable(spec).ok());
  ASSERT_EQ(first.Stop(), 0);
  const std::string path = (dir_ / "db").string();
  int n = 0;
  for (const char* alteration :
       {"DROP TABLE fold", "PRAGMA user_version=3",
        "INSERT INTO log(id, table_id, data) VALUES(9223372036854775000, 1, x'')"}) {
    const fs::path copy = dir_ / ("altered" + std::to_string(n));
    fs::copy_file(path, copy);
    {
      auto db = store::Database::Open(copy.string(), {});
      ASSERT_TRUE(db.ok());
      ASSERT_TRUE((*db)->Exec(alteration).ok()) << alteration;
      ASSERT_TRUE((*db)->Exec("PRAGMA wal_checkpoint(TRUNCATE)").ok());
    }
    std::ifstream in(copy, std::ios::binary);
    const std::string before(std::istreambuf_iterator<char>(in), {});
    const std::string name = "altered" + std::to_string(n++);
    EXPECT_EQ(Refused(name, {"--listen=" + Unix("sock"), "--db=" + copy.string()}), 2)
        << alteration << ": " << Log(name);
    EXPECT_NE(Log(name).find("it was altered"), std::string::npos) << Log(name);
    std::ifstream again(copy, std::ios::binary);
    EXPECT_EQ(std::string(std::istreambuf_iterator<char>(again), {}), before) << alteration;
  }
  // A table whose configuration cannot be read serves, and the start-up
  // warning says what the API says: delete it (it said "until reset").
  {
    auto db = store::Database::Open((dir_ / "db").string(), {});
    ASSERT_TRUE(db.ok());
    ASSERT_TRUE((*db)->Exec("UPDATE tables SET rule = 'nonsense' WHERE name = 't'").ok());
  }
  DaemonProcess& unreadable = Serve("unreadable", Unix("sock"), args);
  EXPECT_NE(Log("unreadable").find("table \"t\" is damaged"), std::string::npos)
      << Log("unreadable");
  EXPECT_NE(Log("unreadable").find("it cannot be read; delete it"), std::string::npos)
      << Log("unreadable");
  EXPECT_EQ(unreadable.Stop(), 0);
}

// Finding 2: parameters inside their documented ranges made entries
// infinite or NaN (kesten a=1e-300 gave estimate inf at the first
// observation), and after a clean restart ccbetad exited 2 with every table
// of the file out of reach. Each table here is updated by the returns that
// broke it, synced, and the server restarted: every entry finite, every
// table loaded whole and still learning.
TEST_F(HostileInputTest, LegalParametersNeverBrickTheDatabase) {
  const std::vector<std::string> args = {"--listen=" + Unix("sock"), Db("db")};
  DaemonProcess& server = Serve("first", Unix("sock"), args);
  auto client = Client::Connect(Unix("sock"), {});
  struct Case {
    std::string name;
    std::function<void(v1::Rule*)> rule;
  };
  const std::vector<Case> cases = {
      {"kesten", [](v1::Rule* r) { r->mutable_kesten()->set_a(1e-300); }},
      {"stc", [](v1::Rule* r) { r->mutable_stc()->set_tau(1e-300); }},
      {"stc-b0", [](v1::Rule* r) { r->mutable_stc()->set_initial_beta(1e-300); }},
      {"autostep", [](v1::Rule* r) {
         r->mutable_autostep()->set_mu(1e6);
         r->mutable_autostep()->set_tau(1e-300);
       }},
      {"idbd", [](v1::Rule* r) { r->mutable_idbd()->set_theta(1e6); }},
      {"osa", [](v1::Rule* r) { r->mutable_osa()->set_nu(1.0); }},
      {"mcclain", [](v1::Rule* r) { r->mutable_mcclain()->set_target(1.0); }},
      {"adam", [](v1::Rule* r) {
         r->mutable_adam()->set_beta1(std::nextafter(1.0, 0.0));
         r->mutable_adam()->set_epsilon(1e-300);
       }},
      {"rmsprop", [](v1::Rule* r) { r->mutable_rmsprop()->set_eta(1e100); }},
      {"fixed", [](v1::Rule* r) { r->mutable_fixed()->set_beta(1.0); }},
      {"ccbeta-raw", [](v1::Rule* r) {
         r->mutable_ccbeta()->set_k(1.0);
         r->mutable_ccbeta()->set_normalisation(v1::NORMALISATION_RAW);
       }},
  };
  LockstepStream::Options o;
  o.producer_id = "brick";
  auto stream = *LockstepStream::Open(client.get(), o);
  const std::vector<double> returns = {1,     -1e100, 1e100, -1e100, 1e100, 1e-300, 0,
                                       1e100, 1e100,  -3,    1e100,  -1e100};
  for (const Case& c : cases) {
    v1::Table spec;
    spec.set_name(c.name);
    spec.add_shape(2);
    c.rule(spec.mutable_rule());
    absl::StatusOr<v1::Table> created = client->CreateTable(spec);
    ASSERT_TRUE(created.ok()) << c.name << ": " << created.status();
    for (double z : returns) {
      const uint64_t key = 0;
      absl::StatusOr<UpdateStream::Result> r = stream->Apply(c.name, {&key, 1}, {&z, 1});
      ASSERT_TRUE(r.ok()) << c.name << ": " << r.status();
      ASSERT_TRUE(r->status.ok()) << c.name << ": " << r->status;
      EXPECT_TRUE(std::isfinite(r->estimates[0]) && r->betas[0] >= 0 &&
                  r->betas[0] <= 1)
          << c.name << " after " << z << ": estimate " << r->estimates[0] << ", beta "
          << r->betas[0];
    }
  }
  ASSERT_TRUE(stream->Sync().ok());
  stream.reset();
  ASSERT_EQ(server.Stop(), 0);
  DaemonProcess& again = Serve("second", Unix("sock"), args);
  client = Client::Connect(Unix("sock"), {});
  absl::StatusOr<std::vector<v1::Table>> tables = client->ListTables();
  ASSERT_TRUE(tables.ok()) << tables.status() << Log("second");
  EXPECT_EQ(tables->size(), cases.size());
  for (const v1::Table& t : *tables) EXPECT_EQ(t.damage(), "") << t.name();
  EXPECT_EQ(Log("second").find("damaged"), std::string::npos) << Log("second");
  EXPECT_EQ(again.Stop(), 0);
}

// Finding 2: Restore took states no rule can produce (beta 5, cc -7,
// variance -1, count 2^64-1, which wraps) and the next update made NaN.
TEST_F(HostileInputTest, RestoreTakesOnlyStatesTheRuleCanProduce) {
  Serve("server", Unix("sock"), {"--listen=" + Unix("sock"), Db("db")});
  auto client = Client::Connect(Unix("sock"), {});
  v1::Table spec;
  spec.set_name("q");
  spec.add_shape(4);
  ASSERT_TRUE(client->CreateTable(spec).ok());
  spec.set_name("r");
  spec.mutable_rule()->mutable_reducing();
  ASSERT_TRUE(client->CreateTable(spec).ok());
  auto entry = [](std::function<void(v1::Entry&)> change) {
    v1::Entry e;
    e.set_key(1);
    e.set_estimate(2.0);
    e.set_beta(0.5);
    e.set_cc(0.25);
    e.set_count(3);
    e.set_variance(0.1);
    for (double v : {1.5, 0.5, 1.0}) e.add_rule_state(v);
    change(e);
    return e;
  };
  // The base state is one ccBeta can hold; each change makes it impossible.
  ASSERT_TRUE(client->Restore("q", {entry([](v1::Entry&) {})}).ok());
  const std::vector<std::pair<std::string, std::function<void(v1::Entry&)>>> bad = {
      {"beta 5", [](v1::Entry& e) { e.set_beta(5); }},
      {"beta -0.1", [](v1::Entry& e) { e.set_beta(-0.1); }},
      {"cc -7", [](v1::Entry& e) { e.set_cc(-7); }},
      {"variance -1", [](v1::Entry& e) { e.set_variance(-1); }},
      {"count 2^64-1", [](v1::Entry& e) { e.set_count(UINT64_MAX); }},
      // Accepted before, and updates then took it past what a load takes.
      {"count 2^62", [](v1::Entry& e) { e.set_count(uint64_t{1} << 62); }},
      {"count 0 with state", [](v1::Entry& e) { e.set_count(0); }},
      {"estimate 1e101", [](v1::Entry& e) { e.set_estimate(1e101); }},
      {"negative sum", [](v1::Entry& e) { e.set_rule_state(0, -1); }},
      {"sign error 0.5", [](v1::Entry& e) { e.set_rule_state(2, 0.5); }},
      {"inf state", [](v1::Entry& e) { e.set_rule_state(1, INFINITY); }},
  };
  auto before = client->Lookup("q", {1});
  for (const auto& [what, change] : bad) {
    absl::StatusOr<uint64_t> r = client->Restore("q", {entry(change)});
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << what;
  }
  EXPECT_EQ(client->Lookup("q", {1})->at(0).SerializeAsString(),
            before->at(0).SerializeAsString());
  // A rule without state: any state is impossible; count 2^64-1 would make
  // reducing's 1/(count + 1) infinite.
  EXPECT_EQ(client->Restore("r", {entry([](v1::Entry&) {})}).status().code(),
            absl::StatusCode::kInvalidArgument);
  v1::Entry wraps = entry([](v1::Entry& e) {
    e.set_count(UINT64_MAX);
    e.set_cc(0);
    for (int i = 0; i < 3; ++i) e.set_rule_state(i, 0);
  });
  EXPECT_EQ(client->Restore("r", {wraps}).status().code(), absl::StatusCode::kInvalidArgument);
  // Counts within bounds each, whose sum would wrap the table's total.
  spec.set_name("r8");
  spec.set_shape(0, 8);
  ASSERT_TRUE(client->CreateTable(spec).ok());
  std::vector<v1::Entry> many;
  for (uint64_t key = 0; key < 5; ++key) {
    v1::Entry e = wraps;
    e.set_key(key);
    e.set_count(uint64_t{1} << 61);
    many.push_back(e);
  }
  EXPECT_EQ(client->Restore("r8", many).status().code(), absl::StatusCode::kInvalidArgument);
  many.pop_back();
  EXPECT_TRUE(client->Restore("r8", many).ok());  // 4 * 2^61 = 2^63 fits
}

// Finding 2: one table the server could not load made it exit 2 for the
// whole file. Now that table is reported damaged and refuses updates, the
// others serve, a reset repairs it, and the repair is durable.
TEST_F(HostileInputTest, ADamagedTableLeavesTheOthersServing) {
  const std::vector<std::string> args = {"--listen=" + Unix("sock"), Db("db")};
  {
    DaemonProcess& server = Serve("first", Unix("sock"), args);
    auto client = Client::Connect(Unix("sock"), {});
    for (const char* name : {"good", "bad"}) {
      v1::Table spec;
      spec.set_name(name);
      spec.add_shape(8);
      ASSERT_TRUE(client->CreateTable(spec).ok());
    }
    LockstepStream::Options o;
    o.producer_id = "p";
    auto stream = *LockstepStream::Open(client.get(), o);
    // Every entry, so that the chunk is stored whole (not as log records).
    const uint64_t keys[] = {0, 1, 2, 3, 4, 5, 6, 7};
    const double values[] = {0.5, 0.25, 0.5, 0.25, 0.5, 0.25, 0.5, 0.25};
    ASSERT_TRUE(stream->Apply("good", keys, values).ok());
    ASSERT_TRUE(stream->Apply("bad", keys, values).ok());
    ASSERT_TRUE(stream->Sync().ok());
    stream.reset();
    ASSERT_EQ(server.Stop(), 0);
  }
  {  // An entry of "bad" becomes NaN on disk (a bad disk, a bad tool).
    auto db = store::Database::Open((dir_ / "db").string(), {});
    ASSERT_TRUE(db.ok());
    auto read = (*db)->Prepare(
        "SELECT key, data FROM chunks WHERE key >> 32 = (SELECT id FROM tables WHERE name = "
        "'bad')");
    ASSERT_TRUE(read.ok());
    ASSERT_TRUE(*read->Step());
    const int64_t chunk_key = read->ColumnInt(0);
    absl::Span<const uint8_t> blob = read->ColumnBlob(1);
    std::vector<uint8_t> data(blob.begin(), blob.end());
    read = absl::CancelledError();  // finalized before the write
    const double nan = std::nan("");
    std::memcpy(data.data(), &nan, sizeof nan);  // entry 0's estimate
    auto write = (*db)->Prepare("UPDATE chunks SET data = ? WHERE key = ?");
    ASSERT_TRUE(write.ok());
    ASSERT_TRUE(write->BindBlob(0, data).ok());
    ASSERT_TRUE(write->BindInt(1, chunk_key).ok());
    ASSERT_TRUE(write->Step().ok());
  }
  std::vector<std::string> with_web = args;
  with_web.push_back("--http_listen=127.0.0.1:0");
  DaemonProcess& server = Serve("second", Unix("sock"), with_web);
  EXPECT_NE(Log("second").find("table \"bad\" is damaged"), std::string::npos) << Log("second");
  auto client = Client::Connect(Unix("sock"), {});
  EXPECT_EQ(client->GetTable("good")->damage(), "");
  EXPECT_NE(client->GetTable("bad")->damage(), "");
  // The web view's table list says so too (only for the damaged one).
  std::smatch port;
  const std::string log = Log("second");
  ASSERT_TRUE(std::regex_search(log, port, std::regex("web view on http://127.0.0.1:([0-9]+)/")))
      << log;
  const testing::HttpResponse tables = testing::HttpGet(std::stoi(port[1]), "/api/tables");
  ASSERT_EQ(tables.status, 200) << tables.body;
  EXPECT_EQ(std::regex_search(tables.body, std::regex(R"("damage":"[^"]+")")), true)
      << tables.body;
  EXPECT_EQ(tables.body.find("\"damage\""), tables.body.rfind("\"damage\"")) << tables.body;
  LockstepStream::Options o;
  o.producer_id = "p2";
  auto stream = *LockstepStream::Open(client.get(), o);
  const uint64_t key = 1;
  const double value = 1.0;
  absl::StatusOr<UpdateStream::Result> refused = stream->Apply("bad", {&key, 1}, {&value, 1});
  EXPECT_EQ(refused.ok() ? refused->status.code() : refused.status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(std::isnan(client->Lookup("bad", {0})->at(0).estimate()));  // readable as stored
  absl::StatusOr<UpdateStream::Result> good = stream->Apply("good", {&key, 1}, {&value, 1});
  ASSERT_TRUE(good.ok() && good->status.ok());
  ASSERT_TRUE(client->ResetTable("bad").ok());
  EXPECT_EQ(client->GetTable("bad")->damage(), "");
  absl::StatusOr<UpdateStream::Result> repaired = stream->Apply("bad", {&key, 1}, {&value, 1});
  ASSERT_TRUE(repaired.ok() && repaired->status.ok());
  ASSERT_TRUE(stream->Sync().ok());
  stream.reset();
  ASSERT_EQ(server.Stop(), 0);
  Serve("third", Unix("sock"), args);
  client = Client::Connect(Unix("sock"), {});
  EXPECT_EQ(client->GetTable("bad")->damage(), "");
  EXPECT_EQ(client->Lookup("bad", {1})->at(0).estimate(), 1.0);
}

int Threads(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("Threads:", 0) == 0) return std::stoi(line.substr(8));
  }
  return -1;
}

// Finding 5: Backup checked the name, created it with O_EXCL, closed it,
// and SQLite opened the name again: a symbolic link swapped in meanwhile
// sent the copy outside --backup_dir (52 of 100 tries overwrote a file
// there). Here another user (nobody) who may write in the backup folder
// toggles links to outside under every name the backups use, and a
// subfolder between a folder and a link to outside, while 200 backups run:
// nothing outside changes, and every backup is a real file or refused.
TEST_F(HostileInputTest, BackupNeverWritesOutsideItsFolderWhateverIsSwappedIn) {
  ASSERT_EQ(::geteuid(), 0u) << "this test runs the attacker as another user: run it as root";
  fs::create_directories(dir_ / "backups" / "sub");
  fs::create_directories(dir_ / "outside");
  fs::permissions(dir_ / "backups", fs::perms::all);  // anyone may write in it
  fs::permissions(dir_ / "backups" / "sub", fs::perms::all);
  Serve("server", Unix("sock"),
        {"--listen=" + Unix("sock"), Db("db"), "--backup_dir=" + (dir_ / "backups").string()});
  auto client = Client::Connect(Unix("sock"), {});
  v1::Table spec;
  spec.set_name("q");
  spec.add_shape(64);
  ASSERT_TRUE(client->CreateTable(spec).ok());
  // The victim: an SQLite file outside the folder (a copy of a backup).
  ASSERT_TRUE(client->Backup("first.db").ok());
  fs::copy_file(dir_ / "backups" / "first.db", dir_ / "outside" / "victim.db");
  fs::permissions(dir_ / "outside", fs::perms::all);
  const std::string victim = Slurp(dir_ / "outside" / "victim.db");
  constexpr int kTries = 100;
  // Everything the attacker needs, made before fork (after it, only system
  // calls: the test has threads).
  std::vector<std::string> names;
  for (int i = 0; i < kTries; ++i) {
    names.push_back((dir_ / "backups" / ("b" + std::to_string(i) + ".db")).string());
  }
  const std::string target = (dir_ / "outside" / "victim.db").string();
  const std::string sub = (dir_ / "backups" / "sub").string();
  const std::string outside = (dir_ / "outside").string();
  const pid_t attacker = fork();
  ASSERT_GE(attacker, 0);
  if (attacker == 0) {
    if (setgid(65534) != 0 || setuid(65534) != 0) _exit(3);
    const time_t end = time(nullptr) + 60;  // bounded, whatever happens to the test
    for (int round = 0; time(nullptr) < end; ++round) {
      for (const std::string& name : names) {
        // Now a link to outside, now nothing (a real backup there stays:
        // unlink of a link only, by its owner).
        // And a file just claimed but not yet written (how the old code
        // was beaten) is swapped for the link.
        if (symlink(target.c_str(), name.c_str()) != 0) {
          struct stat st;
          if (lstat(name.c_str(), &st) == 0 && (S_ISLNK(st.st_mode) || st.st_size == 0)) {
            unlink(name.c_str());
            // Losing the race to the server is part of the attack.
            if (!S_ISLNK(st.st_mode) && symlink(target.c_str(), name.c_str()) != 0) continue;
          }
        }
        if (round % 2 == 0) {
          rmdir(sub.c_str());
          if (symlink(outside.c_str(), sub.c_str()) != 0) continue;  // a race lost: fine
        } else {
          unlink(sub.c_str());
          mkdir(sub.c_str(), 0777);
        }
      }
    }
    _exit(0);
  }
  int ok = 0, refused = 0;
  for (int i = 0; i < kTries; ++i) {
    for (const std::string& path :
         {"b" + std::to_string(i) + ".db", "sub/s" + std::to_string(i) + ".db"}) {
      absl::StatusOr<uint64_t> r = client->Backup(path);
      if (r.ok()) {
        ++ok;
      } else {
        ++refused;
        EXPECT_TRUE(r.status().code() == absl::StatusCode::kAlreadyExists ||
                    r.status().code() == absl::StatusCode::kInvalidArgument)
            << path << ": " << r.status();
      }
    }
  }
  kill(attacker, SIGKILL);
  int status = 0;
  waitpid(attacker, &status, 0);
  EXPECT_EQ(Slurp(dir_ / "outside" / "victim.db"), victim);
  std::vector<std::string> left;
  for (const auto& e : fs::directory_iterator(dir_ / "outside")) {
    left.push_back(e.path().filename());
  }
  EXPECT_EQ(left, std::vector<std::string>{"victim.db"});
  std::printf("backups under attack: %d written, %d refused\n", ok, refused);
  EXPECT_GT(ok, 0);
  EXPECT_GT(refused, 0);  // the attacker did get in the way
  for (const auto& e : fs::recursive_directory_iterator(dir_)) {  // no scratch folder left
    EXPECT_EQ(e.path().filename().string().find(".ccbeta-backup-"), std::string::npos) << e.path();
  }
}

// One raw session: opens it for `producer` and returns the server's
// last_applied_seq, or the status the server ended the call with.
struct RawSession {
  grpc::ClientContext context;
  std::unique_ptr<grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>> stream;
};
absl::StatusOr<uint64_t> OpenSession(Client& client, const std::string& producer,
                                     RawSession& session) {
  session.context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  session.stream = client.stub()->Update(&session.context);
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(producer);
  v1::UpdateResponse opened;
  if (session.stream->Write(open) && session.stream->Read(&opened) && opened.has_opened()) {
    return opened.opened().last_applied_seq();
  }
  const grpc::Status s = session.stream->Finish();
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message());
}
void CloseSession(RawSession& session) {
  session.stream->WritesDone();
  v1::UpdateResponse ignored;
  while (session.stream->Read(&ignored)) {
  }
  session.stream->Finish().IgnoreError();
}

// Finding 9: every new producer_id was kept for ever, in memory and as a
// row. Now an idle one is forgotten after --producer_ttl, one with an open
// session never, and new ones past --max_producers are refused.
TEST_F(HostileInputTest, IdleProducersAreForgottenAndNewOnesPastTheCapRefused) {
  Serve("server", Unix("sock"),
        {"--listen=" + Unix("sock"), Db("db"), "--producer_ttl=1s", "--max_producers=2"});
  auto client = Client::Connect(Unix("sock"), {});
  v1::Table spec;
  spec.set_name("q");
  spec.add_shape(4);
  ASSERT_TRUE(client->CreateTable(spec).ok());
  auto apply_one = [&](const std::string& producer) {
    UpdateStream::Options options;
    options.producer_id = producer;
    auto stream = UpdateStream::Open(client->stub(), options, [](const UpdateStream::Result&) {});
    ASSERT_TRUE(stream.ok());
    ASSERT_TRUE((*stream)->Add("q", 1, 0.5).ok());
    ASSERT_TRUE((*stream)->Drain(absl::Seconds(30), /*durable=*/true).ok());
  };
  auto batch = [](uint64_t seq, uint64_t key) {
    v1::UpdateRequest b;
    b.mutable_batch()->set_seq(seq);
    b.mutable_batch()->set_table("q");
    b.mutable_batch()->add_keys(key);
    b.mutable_batch()->add_values(1.0);
    return b;
  };
  apply_one("idle");
  // Sessions that only open take no room (a hundred fresh ids here).
  for (int i = 0; i < 100; ++i) {
    RawSession looking;
    ASSERT_EQ(OpenSession(*client, "looker" + std::to_string(i), looking).value_or(99), 0u);
    CloseSession(looking);
  }
  RawSession pinned;
  ASSERT_EQ(OpenSession(*client, "pinned", pinned).value_or(99), 0u);
  v1::UpdateResponse result;
  ASSERT_TRUE(pinned.stream->Write(batch(1, 2)) && pinned.stream->Read(&result));
  EXPECT_EQ(result.result().error_code(), 0) << result.result().error_message();
  // Two producers known: a third's first batch is refused, its seq unused.
  RawSession third;
  ASSERT_EQ(OpenSession(*client, "third", third).value_or(99), 0u);
  ASSERT_TRUE(third.stream->Write(batch(1, 3)) && third.stream->Read(&result));
  EXPECT_EQ(result.result().error_code(), static_cast<int>(absl::StatusCode::kResourceExhausted));
  EXPECT_NE(result.result().error_message().find("--max_producers"), std::string::npos)
      << result.result().error_message();
  CloseSession(third);

  // "idle" is remembered (seq 1) until its TTL and a scan (1/8 of it) pass.
  uint64_t last = 1;
  int polls = 0;
  for (; polls < 300 && last != 0; ++polls) {
    absl::SleepFor(absl::Milliseconds(100));
    RawSession probe;
    absl::StatusOr<uint64_t> seen = OpenSession(*client, "idle", probe);
    ASSERT_TRUE(seen.ok()) << seen.status();
    last = *seen;
    CloseSession(probe);
  }
  EXPECT_EQ(last, 0u) << "still remembered after " << polls << " polls of 100 ms";
  EXPECT_GE(polls, 8) << "forgotten before its TTL of 1 s";
  // Its row is gone from the file too (read beside the running server).
  store::Database::Options read_only;
  read_only.read_only = true;
  auto db = store::Database::Open((dir_ / "db").string(), read_only);
  ASSERT_TRUE(db.ok()) << db.status();
  EXPECT_EQ(*(*db)->QueryInt("SELECT count(*) FROM producers WHERE producer_id = 'idle'"), 0);
  // The pinned session outlived many TTLs and still works: seq 2 follows
  // its seq 1 (a forgotten producer would see a gap).
  ASSERT_TRUE(pinned.stream->Write(batch(2, 2)) && pinned.stream->Read(&result));
  EXPECT_EQ(result.result().error_code(), 0) << result.result().error_message();
  EXPECT_FALSE(result.result().duplicate());
  CloseSession(pinned);
}

// Finding 6: every Backup left a thread until shutdown (at ~32,500 the
// process ran out of mappings). Finding 12: a path with NUL was OK and wrote
// a shorter name; a 300-byte name was UNIMPLEMENTED (a swallowed exception).
TEST_F(HostileInputTest, BackupsLeaveNoThreadAndBadNamesAreInvalidArgument) {
  fs::create_directories(dir_ / "backups");
  DaemonProcess& server = Serve("server", Unix("sock"),
                                {"--listen=" + Unix("sock"), Db("db"),
                                 "--backup_dir=" + (dir_ / "backups").string()});
  auto client = Client::Connect(Unix("sock"), {});
  ASSERT_TRUE(client->Backup("warm.db").ok());
  const int threads = Threads(server.pid());
  for (int i = 0; i < 200; ++i) ASSERT_TRUE(client->Backup("b" + std::to_string(i)).ok()) << i;
  // A thread per backup would be 200 more. gRPC's own pool grows by a few
  // under load (16 -> 18 was seen with a flood running beside this test).
  EXPECT_LE(Threads(server.pid()), threads + 8) << "threads before: " << threads;
  const std::vector<std::string> bad = {std::string("a\0b", 3),
                                        std::string(300, 'x'),
                                        std::string(2000, 'y'),
                                        "a/" + std::string(256, 'z'),
                                        "new\nline",
                                        "\x1b[2J",
                                        "a//b",
                                        "./a",
                                        "a/./b",
                                        "../a",
                                        "/abs",
                                        "",
                                        "nosuchdir/x"};
  for (const std::string& path : bad) {
    EXPECT_EQ(client->Backup(path).status().code(), absl::StatusCode::kInvalidArgument)
        << absl::CEscape(path);
  }
  EXPECT_FALSE(fs::exists(dir_ / "backups" / "a"));  // the NUL did not make "a"
  EXPECT_EQ(client->Backup("warm.db").status().code(), absl::StatusCode::kAlreadyExists);
}

#if defined(__SANITIZE_ADDRESS__)
constexpr bool kAsan = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr bool kAsan = true;
#else
constexpr bool kAsan = false;
#endif
#else
constexpr bool kAsan = false;
#endif

double RssMiB(pid_t pid) { return ResidentMiB(pid); }

// Starts a ccbetad on a free loopback port; returns "127.0.0.1:PORT".
std::string ServeOnLoopback(DaemonProcess& d, const fs::path& log) {
  std::smatch port;
  std::string text;
  const absl::Time end = absl::Now() + absl::Seconds(30);
  while (absl::Now() < end && !d.Exited()) {
    text = Slurp(log);
    if (std::regex_search(text, port, std::regex(R"(\(port (\d+)\))"))) break;
    absl::SleepFor(absl::Milliseconds(20));
  }
  return port.size() == 2 ? "127.0.0.1:" + port[1].str() : "";
}

// Finding 4: HTTP/2 floods before any authentication grew ccbetad's memory
// by gigabytes. Streams opened and never ended are now bounded per
// connection (SETTINGS_MAX_CONCURRENT_STREAMS 100); the flood tool
// (tests/faults/h2_flood.py) measured 408 MB for 20,000 such streams before,
// 15-22 MB after for 100,000. Rapid reset (HEADERS + RST_STREAM) is bounded
// by nothing in Debian's gRPC 1.51 (docs/SECURITY.md): here it must only
// leave the server alive and serving. Memory is judged in the normal build
// (ASan's allocator is not the server's).
TEST_F(HostileInputTest, HttpTwoFloodsAreBoundedOrAtLeastSurvived) {
  // With tokens, as found: the flood sends none.
  std::ofstream(dir_ / "tokens") << "admin-token-0123456789 admin\n";
  fs::permissions(dir_ / "tokens", fs::perms::owner_read | fs::perms::owner_write);
  DaemonProcess& server =
      Run("server", {"--listen=127.0.0.1:0", Db("db"), "--tokens=" + (dir_ / "tokens").string(),
                     "--allow_insecure_tokens", "--trim_memory_every=1s"});
  const std::string address = ServeOnLoopback(server, dir_ / "server.log");
  ASSERT_FALSE(address.empty()) << Log("server");
  Client::Options o;
  o.token = "admin-token-0123456789";
  ASSERT_TRUE(server.WaitServing(address, absl::Seconds(30), o)) << Log("server");
  auto flood = [&](const std::string& name, std::vector<std::string> args) {
    args.insert(args.begin(), {H2_FLOOD_PATH, "--target", address});
    DaemonProcess tool("/usr/bin/python3", args);
    tool.set_output((dir_ / (name + ".log")).string());
    EXPECT_TRUE(tool.Start());
    EXPECT_EQ(tool.Wait(), 0) << Log(name);
    return Log(name);
  };
  const double before = RssMiB(server.pid());
  const std::string open_streams = flood(
      "headers-only",
      {"--attack", "headers-only", "--count", "20000", "--seconds", "40", "--wait-settings",
       "--hold", "1"});
  absl::SleepFor(absl::Seconds(2));
  const double after = RssMiB(server.pid());
  std::printf("open-stream flood, 20000 streams: ccbetad RSS %.1f -> %.1f MiB; %s\n", before,
              after, open_streams.c_str());
  if (!kAsan) {
    EXPECT_LT(after - before, 100) << open_streams;  // 408 MB unbounded; 15-22 bounded
  }
  // Rapid reset is not bounded on gRPC 1.51 (docs/SECURITY.md), but what it
  // took is given back once the connection closes (--trim_memory_every):
  // 20,000 resets took 405-418 MB and kept them.
  const double before_reset = RssMiB(server.pid());
  const std::string resets =
      flood("rapid-reset", {"--attack", "rapid-reset", "--count", kAsan ? "5000" : "20000",
                            "--seconds", "40", "--hold", "1"});
  // The server parses the backlog after the client is gone (RSS climbs to
  // ~410 MB then): settled means under the bound for 3 s in a row, within
  // 20 s.
  double peak = 0, settled = 0;
  int below = 0;
  for (int i = 0; i < 200 && below < 30; ++i) {
    absl::SleepFor(absl::Milliseconds(100));
    settled = RssMiB(server.pid());
    peak = std::max(peak, settled);
    below = settled - before_reset < 50 ? below + 1 : 0;
  }
  std::printf("rapid-reset flood: ccbetad RSS %.1f MiB before, %.1f at most after the "
              "connection closed, %.1f at the end; %s\n",
              before_reset, peak, settled, resets.c_str());
  if (!kAsan) {
    EXPECT_LT(settled - before_reset, 50) << "kept after the flood: " << settled << " MiB";
  }
  EXPECT_TRUE(Client::Connect(address, o)->ListTables().ok());  // alive, and serving
}

// The outsider review: gRPC core logs a line per request whose metadata it
// refuses (here a bad content-type, new on every stream), before any token
// is checked, with the client's bytes in it raw: 300 requests wrote 300
// lines (1.2 MB with 4 KB values), and a value could forge a line
// ("ccbetad: stopped cleanly") or send escapes to a terminal. Now its lines
// are escaped and at most 20 a second go out.
TEST_F(HostileInputTest, GrpcsOwnLogLinesAreEscapedAndBounded) {
  DaemonProcess& server = Run("server", {"--listen=127.0.0.1:0", Db("db")});
  const std::string address = ServeOnLoopback(server, dir_ / "server.log");
  ASSERT_FALSE(address.empty()) << Log("server");
  ASSERT_TRUE(server.WaitServing(address, absl::Seconds(30))) << Log("server");
  const std::string forged = "text/x\x1b[31mRED\nccbetad: stopped cleanly\n";
  const absl::Time start = absl::Now();
  DaemonProcess tool("/usr/bin/python3",
                     {H2_FLOOD_PATH, "--target", address, "--attack", "rapid-reset", "--count",
                      "300", "--seconds", "20", "--hold", "1", "--content-type", forged,
                      "--vary-content-type"});
  tool.set_output((dir_ / "tool.log").string());
  ASSERT_TRUE(tool.Start());
  EXPECT_EQ(tool.Wait(), 0) << Log("tool");
  const double seconds = absl::ToDoubleSeconds(absl::Now() - start);
  const std::string log = Log("server");
  EXPECT_EQ(log.find('\x1b'), std::string::npos) << "an escape reached the log";
  EXPECT_EQ(log.find("\nccbetad: stopped cleanly"), std::string::npos) << "a forged line";
  size_t lines = 0;
  for (size_t at = log.find("Error parsing metadata"); at != std::string::npos;
       at = log.find("Error parsing metadata", at + 1)) {
    ++lines;
  }
  EXPECT_GT(lines, 0u) << "the bad requests were not refused by gRPC: " << log.substr(0, 2000);
  EXPECT_LE(lines, 20 * (static_cast<size_t>(seconds) + 2)) << seconds << " s";
  EXPECT_NE(log.find("\\x1b[31mRED\\x0accbetad: stopped cleanly"), std::string::npos)
      << log.substr(0, 2000);
  std::printf("300 requests with a bad content-type in %.1f s: %zu gRPC log lines\n", seconds,
              lines);
  EXPECT_EQ(server.Stop(), 0);
}

}  // namespace
}  // namespace ccbeta
