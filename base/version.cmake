# Run at every build (cmake -P): writes OUT from version.cc.in with VERSION
# and the source tree's git revision, touching OUT only when its text
# changes, so that a build without a new commit recompiles nothing.
#   cmake -DSOURCE_DIR=... -DVERSION=... -DIN=... -DOUT=... -P version.cmake
set(CCBETA_VERSION "${VERSION}")
set(CCBETA_REVISION "unknown")
find_program(GIT git)
if(DEFINED ENV{CCBETA_REVISION} AND NOT "$ENV{CCBETA_REVISION}" STREQUAL "")
  # A tree without its .git (a container build, a source tarball) is told.
  set(CCBETA_REVISION "$ENV{CCBETA_REVISION}")
  if(NOT CCBETA_REVISION MATCHES "^[0-9A-Za-z._+-]+$")
    message(FATAL_ERROR "CCBETA_REVISION must be letters, digits and ._+-, not: ${CCBETA_REVISION}")
  endif()
elseif(GIT AND EXISTS "${SOURCE_DIR}/.git")
  execute_process(COMMAND "${GIT}" -C "${SOURCE_DIR}" rev-parse --short=12 HEAD
                  OUTPUT_VARIABLE head OUTPUT_STRIP_TRAILING_WHITESPACE
                  RESULT_VARIABLE head_failed ERROR_QUIET)
  if(NOT head_failed AND head)
    set(CCBETA_REVISION "${head}")
    # Uncommitted changes to tracked files (untracked ones do not count).
    execute_process(COMMAND "${GIT}" -C "${SOURCE_DIR}" diff-index --quiet HEAD --
                    RESULT_VARIABLE dirty ERROR_QUIET)
    if(dirty)
      set(CCBETA_REVISION "${head}-dirty")
    endif()
  endif()
endif()
configure_file("${IN}" "${OUT}" @ONLY)
