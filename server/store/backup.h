// Backups into a folder (`ccbetad --backup_dir`), safe against whoever else
// can write in that folder: a name that leaves it (through "..", an absolute
// path or a symbolic link swapped in at any moment), an existing file, a
// name that is not a plain relative path. Nothing outside the folder is ever
// written, and no file is ever overwritten.
//
// How: the target's folder is reached from the backup folder one component
// at a time with `openat(O_NOFOLLOW)`, so no link is followed; SQLite writes
// the copy into a fresh private folder (mode 0700) in the target's folder if
// only this user can change names there, else beside the database; the
// finished copy is then moved to its name with `renameat2(RENAME_NOREPLACE)`
// (or copied into a file made with `O_CREAT | O_EXCL | O_NOFOLLOW` when the
// two are on different filesystems). SQLite never opens a name that another
// user could redirect.
//
// Thread-safe: each call works on its own descriptors.

#ifndef CCBETA_SERVER_STORE_BACKUP_H_
#define CCBETA_SERVER_STORE_BACKUP_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace ccbeta::store {

// At most 1,024 bytes in all, 255 per component.
inline constexpr size_t kMaxBackupPathBytes = 1024;

// InvalidArgument unless `relative` is a relative path of 1 to 1,024 bytes
// whose components are 1 to 255 bytes each, none "." or "..", with no NUL or
// other control character, and valid UTF-8.
absl::Status CheckBackupName(const std::string& relative);

// Copies the database at `db_path` (the last completed commit, through a new
// read-only connection) to `relative` inside `backup_dir`, as described
// above. Returns the copy's size in bytes. InvalidArgument for a bad name or
// one whose folders do not exist or are links; AlreadyExists when the name
// is taken; FailedPrecondition when `backup_dir` is empty or unusable;
// ResourceExhausted when the disk is full; Internal for other I/O errors.
// Nothing is left behind on failure.
absl::StatusOr<uint64_t> BackupDatabase(const std::string& db_path, const std::string& backup_dir,
                                        const std::string& relative);

}  // namespace ccbeta::store

#endif  // CCBETA_SERVER_STORE_BACKUP_H_
