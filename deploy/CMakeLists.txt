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

# The Debian package: prefix /usr, the flag files as conffiles (dpkg asks
# before replacing an edited one), the user made and the units loaded on
# install.
set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME ccbeta)
set(CPACK_PACKAGE_VENDOR "ccbeta")
set(CPACK_PACKAGE_CONTACT "ccbeta maintainers <ccbeta@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY
    "ccBeta step sizes as a service: ccbetad, the ccbeta CLI and the robot bridge")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION science)
# The run-time libraries, as dpkg-shlibdeps finds them in the binaries.
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
configure_file(debian/postinst.in ${CMAKE_CURRENT_BINARY_DIR}/debian/postinst @ONLY)
file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/debian/conffiles
     "${CCBETA_CONFDIR}/ccbetad.flags\n${CCBETA_CONFDIR}/bridge.flags\n")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    ${CMAKE_CURRENT_BINARY_DIR}/debian/postinst ${CMAKE_CURRENT_BINARY_DIR}/debian/conffiles)
include(CPack)
