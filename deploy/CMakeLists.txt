# Installing: the programs, the systemd units (their paths filled in for
# this prefix), the services' user, the flag files (never overwriting ones
# already there), the docs; and a Debian package of the same (cpack -G DEB).
#
#   cmake --install build --prefix /usr/local    # what deploy/install.sh runs
#   (cd build && cpack -G DEB)                   # ccbeta_VERSION_ARCH.deb, prefix /usr
include(GNUInstallDirs)

# The flag files live in /etc/ccbeta whatever the prefix (GNUInstallDirs
# would say /usr/local/etc for /usr/local).
set(CCBETA_CONFDIR "/etc/ccbeta" CACHE PATH "where the services' flag files are installed")

# The units name the installed programs, so they are written at install
# time, for the prefix installed to (cmake --install --prefix, or cpack's
# /usr). systemd reads units from PREFIX/lib/systemd/system for /usr and
# /usr/local alike.
install(CODE "
  set(CCBETA_BINDIR \"\${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_BINDIR}\")
  set(CCBETA_DOCDIR \"\${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_DOCDIR}\")
  set(CCBETA_CONFDIR \"${CCBETA_CONFDIR}\")
  foreach(unit ccbetad ccbeta-bridge)
    configure_file(\"${CMAKE_CURRENT_SOURCE_DIR}/systemd/\${unit}.service.in\"
                   \"${CMAKE_CURRENT_BINARY_DIR}/installed/\${unit}.service\" @ONLY)
    file(INSTALL \"${CMAKE_CURRENT_BINARY_DIR}/installed/\${unit}.service\"
         DESTINATION \"\${CMAKE_INSTALL_PREFIX}/lib/systemd/system\")
  endforeach()")
install(FILES systemd/ccbeta.sysusers DESTINATION lib/sysusers.d RENAME ccbeta.conf)
install(TARGETS ccbetad ccbeta ccbeta-bridge ccbeta-fakebot RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# Their manual pages, made by help2man from --help and --version (so they
# say what the program says), compressed as Debian has them.
find_program(HELP2MAN help2man REQUIRED)
set(ccbeta_man_ccbetad "the ccbeta estimator server")
set(ccbeta_man_ccbeta "query and manage the estimator tables of a ccbetad server")
set(ccbeta_man_ccbeta-bridge "run a hexapod robot's control loop through ccbetad")
set(ccbeta_man_ccbeta-fakebot "a fake robot for ccbeta-bridge")
set(man_pages)
foreach(program ccbetad ccbeta ccbeta-bridge ccbeta-fakebot)
  set(page ${CMAKE_CURRENT_BINARY_DIR}/man/${program}.1)
  add_custom_command(OUTPUT ${page}.gz
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/man
    COMMAND ${HELP2MAN} --no-info --no-discard-stderr "--name=${ccbeta_man_${program}}"
            --output=${page} $<TARGET_FILE:${program}>
    COMMAND gzip -9nf ${page}
    DEPENDS ${program} VERBATIM)
  list(APPEND man_pages ${page}.gz)
endforeach()
add_custom_target(ccbeta_man_pages ALL DEPENDS ${man_pages})
install(FILES ${man_pages} DESTINATION ${CMAKE_INSTALL_MANDIR}/man1)
# Every doc the others link to (README's RULES.md and SECURITY.md were not
# shipped), and the API.
file(GLOB ccbeta_docs ${PROJECT_SOURCE_DIR}/docs/*.md)
install(FILES ${PROJECT_SOURCE_DIR}/README.md ${ccbeta_docs}
              ${PROJECT_SOURCE_DIR}/proto/ccbeta/v1/ccbeta.proto
        DESTINATION ${CMAKE_INSTALL_DOCDIR})
# Edited flag files survive reinstalling and upgrading: a file already there
# is left alone (the new defaults go beside it as NAME.dist). file(INSTALL)
# adds DESTDIR itself; EXISTS and COPY_FILE need it spelled out.
foreach(flags ccbetad.flags bridge.flags)
  install(CODE "
    set(target \"\$ENV{DESTDIR}${CCBETA_CONFDIR}/${flags}\")
    if(EXISTS \"\${target}\")
      message(STATUS \"Keeping: \${target} (new defaults: \${target}.dist)\")
      file(COPY_FILE \"${CMAKE_CURRENT_SOURCE_DIR}/config/${flags}\" \"\${target}.dist\")
    else()
      file(INSTALL \"${CMAKE_CURRENT_SOURCE_DIR}/config/${flags}\" DESTINATION \"${CCBETA_CONFDIR}\")
    endif()")
endforeach()

# Every package's copyright and changelog, as Debian policy has them.
configure_file(debian/changelog ${CMAKE_CURRENT_BINARY_DIR}/debian/changelog COPYONLY)
execute_process(COMMAND gzip -9nc ${CMAKE_CURRENT_BINARY_DIR}/debian/changelog
                OUTPUT_FILE ${CMAKE_CURRENT_BINARY_DIR}/debian/changelog.gz)
foreach(component ccbeta dev python)
  set(package_name_ccbeta ccbeta)
  set(package_name_dev ccbeta-dev)
  set(package_name_python python3-ccbeta)
  install(FILES debian/copyright ${CMAKE_CURRENT_BINARY_DIR}/debian/changelog.gz
          DESTINATION ${CMAKE_INSTALL_DATAROOTDIR}/doc/${package_name_${component}}
          COMPONENT ${component})
endforeach()

# The Debian packages (cpack -G DEB), prefix /usr:
#  - ccbeta: the programs, stripped, their debug information in
#    ccbeta-dbgsym (a .ddeb, as Debian's own); units, docs, the flag files as
#    conffiles (dpkg asks before replacing an edited one), the user made and
#    the units loaded on install;
#  - ccbeta-dev: the C++ SDK (headers, static libraries, CMake package,
#    pkg-config file);
#  - python3-ccbeta: the Python client, for Debian's python3.
set(CPACK_GENERATOR DEB)
set(CPACK_DEB_COMPONENT_INSTALL ON)
set(CPACK_COMPONENTS_ALL ccbeta dev python)
set(CPACK_PACKAGE_NAME ccbeta)
set(CPACK_PACKAGE_VENDOR "ccbeta")
# No address for the maintainers exists yet: .invalid says so (RFC 2606)
# instead of pretending; set the real one when there is one.
set(CCBETA_MAINTAINER "ccbeta maintainers <maintainers@ccbeta.invalid>" CACHE STRING
    "the Debian packages' Maintainer")
set(CPACK_PACKAGE_CONTACT "${CCBETA_MAINTAINER}")
# Control files with the permissions Debian requires (postinst 0755).
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)


set(CPACK_DEBIAN_CCBETA_PACKAGE_NAME ccbeta)
set(CPACK_DEBIAN_CCBETA_PACKAGE_SECTION science)
set(CPACK_COMPONENT_CCBETA_DESCRIPTION
    "step sizes chosen by ccBeta, as a service: server, CLI and robot bridge
ccbetad keeps named tables of on-line estimates (Q-values and other running
means updated by the delta rule) and chooses each estimate's step size with
the ccBeta algorithm of Pendrith and Ryan (1997) or another rule of the
field. Learners stream returns to it over gRPC and get estimates and step
sizes back, each update applied exactly once, persisted in SQLite. The
package also has the ccbeta command line and the bridge that runs a
hexapod robot's control loop through the service.")
# The run-time libraries, as dpkg-shlibdeps finds them in the binaries.
set(CPACK_DEBIAN_CCBETA_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_CCBETA_DEBUGINFO_PACKAGE ON)
configure_file(debian/postinst.in ${CMAKE_CURRENT_BINARY_DIR}/debian/postinst @ONLY)
file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/debian/conffiles
     "${CCBETA_CONFDIR}/ccbetad.flags\n${CCBETA_CONFDIR}/bridge.flags\n")
set(CPACK_DEBIAN_CCBETA_PACKAGE_CONTROL_EXTRA
    ${CMAKE_CURRENT_BINARY_DIR}/debian/postinst ${CMAKE_CURRENT_BINARY_DIR}/debian/conffiles)

set(CPACK_DEBIAN_DEV_PACKAGE_NAME ccbeta-dev)
set(CPACK_DEBIAN_DEV_PACKAGE_SECTION libdevel)
set(CPACK_COMPONENT_DEV_DESCRIPTION
    "C++ client library of ccbetad (static), with its CMake and pkg-config files
The client of the ccbetad estimator service for C++ programs: typed calls,
the exactly-once update stream and the lockstep stream, the headers of the
generated API code, and the CMake package (find_package(ccbeta CONFIG),
target ccbeta::client) and pkg-config file (ccbeta) to build against them.")
set(CPACK_DEBIAN_DEV_PACKAGE_DEPENDS
    "libgrpc++-dev (>= 1.51), libprotobuf-dev (>= 3.21), libabsl-dev (>= 0~20220623)")

set(CPACK_DEBIAN_PYTHON_PACKAGE_NAME python3-ccbeta)
set(CPACK_DEBIAN_PYTHON_PACKAGE_SECTION python)
set(CPACK_DEBIAN_PYTHON_PACKAGE_ARCHITECTURE all)
set(CPACK_COMPONENT_PYTHON_DESCRIPTION
    "Python 3 client of ccbetad
The client of the ccbetad estimator service for Python learners: tables,
a lockstep apply, the exactly-once update stream, watch and scan as
iterators, backup and restore; results as numpy arrays where numpy is
installed.")
set(CPACK_DEBIAN_PYTHON_PACKAGE_DEPENDS "python3 (>= 3.11), python3-grpcio, python3-protobuf")
set(CPACK_DEBIAN_PYTHON_PACKAGE_RECOMMENDS "python3-numpy")
include(CPack)
