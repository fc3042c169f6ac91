# libthinkproprio: the C API (include/thinkproprio.h) as an installable library.
#   libthinkproprio.so.<TP_ABI_VERSION>  exports the tp_* functions only (hidden visibility + cmake/thinkproprio.map)
#   libthinkproprio.a                    the same objects, for static linking
# Both are made of the objects already compiled for the layer targets (nothing is compiled twice): tp_runtime and
# every layer it may use, transitively (cmake/layers.cmake), so a layer added under the runtime joins by itself.
# `make install PREFIX=DIR` (cmake --install) puts the header, both libraries, the CLI, the CMake package
# (find_package(thinkproprio CONFIG) -> thinkproprio::thinkproprio, thinkproprio::thinkproprio_static) and
# thinkproprio.pc under DIR; all of it is relocatable (paths relative to the installed files).
# tests/library_test.cpp checks the exports, the SONAME, the dependencies and the installed package.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

# The ABI version, in the SONAME. Bump it on any change that breaks a program built against an older header: a
# removed or changed function, a changed struct layout or enum value. Additions keep it.
set(TP_ABI_VERSION 0)

# The library's layers: runtime, then breadth-first what each may use.
set(TP_LIBRARY_LAYERS "")
set(pending runtime)
while(pending)
  list(POP_FRONT pending folder)
  if(NOT folder IN_LIST TP_LIBRARY_LAYERS)
    list(APPEND TP_LIBRARY_LAYERS ${folder})
    list(APPEND pending ${TP_LAYER_USES_${folder}})
  endif()
endwhile()

# Their objects, and the packages they link (anything that is not a tp_ target).
set(TP_LIBRARY_OBJECTS "")
set(TP_LIBRARY_PACKAGES "")
foreach(folder ${TP_LIBRARY_LAYERS})
  if(NOT TARGET tp_${folder})
    continue()
  endif()
  get_target_property(type tp_${folder} TYPE)
  if(type STREQUAL "STATIC_LIBRARY")
    list(APPEND TP_LIBRARY_OBJECTS $<TARGET_OBJECTS:tp_${folder}>)
  endif()
  get_target_property(links tp_${folder} INTERFACE_LINK_LIBRARIES)
  if(NOT links)
    continue()
  endif()
  foreach(item ${links})
    if(NOT item MATCHES "^tp_")
      list(APPEND TP_LIBRARY_PACKAGES ${item})
    endif()
  endforeach()
endforeach()
list(REMOVE_DUPLICATES TP_LIBRARY_PACKAGES)

# What a program linking libthinkproprio.a needs besides it, as library names for -l (the Debian packages' shared
# libraries, found from the imported targets' files; header-only packages contribute nothing), plus the C++ runtime
# and libm. Names, not paths, so a package update (libsundials_cvode.so.6.4.1 -> 6.4.2) does not break the package.
function(tp_link_names out)
  set(names "")
  foreach(item ${ARGN})
    if(TARGET ${item})
      get_target_property(type ${item} TYPE)
      if(type STREQUAL "INTERFACE_LIBRARY")
        get_target_property(sub ${item} INTERFACE_LINK_LIBRARIES)
        if(sub)
          tp_link_names(sub_names ${sub})
          list(APPEND names ${sub_names})
        endif()
        continue()
      endif()
      get_target_property(file ${item} IMPORTED_LOCATION)
      if(NOT file)
        get_target_property(configs ${item} IMPORTED_CONFIGURATIONS)
        list(GET configs 0 config)
        get_target_property(file ${item} IMPORTED_LOCATION_${config})
      endif()
      get_filename_component(file ${file} NAME)
      if(NOT file MATCHES "^lib(.+)\\.(so|a)(\\..*)?$")
        message(FATAL_ERROR "cmake/library.cmake: cannot name the library of ${item} (${file}) for -l")
      endif()
      list(APPEND names ${CMAKE_MATCH_1})
    elseif(NOT item MATCHES "^\\$<")
      list(APPEND names ${item})
    endif()
  endforeach()
  set(${out} ${names} PARENT_SCOPE)
endfunction()
tp_link_names(TP_STATIC_LINK_NAMES ${TP_LIBRARY_PACKAGES})
list(APPEND TP_STATIC_LINK_NAMES stdc++ m)
list(REMOVE_DUPLICATES TP_STATIC_LINK_NAMES)

set(TP_LIBRARY_DIR ${CMAKE_BINARY_DIR}/lib)
set(TP_VERSION_SCRIPT ${CMAKE_CURRENT_LIST_DIR}/thinkproprio.map)

# (Target names differ from the CLI's `thinkproprio`; the files and exported names are thinkproprio.)
add_library(thinkproprio_shared SHARED ${TP_LIBRARY_OBJECTS})
target_link_libraries(thinkproprio_shared PRIVATE ${TP_LIBRARY_PACKAGES})
target_link_options(thinkproprio_shared PRIVATE "LINKER:--version-script=${TP_VERSION_SCRIPT}" "LINKER:--no-undefined")
target_include_directories(thinkproprio_shared INTERFACE $<BUILD_INTERFACE:${CMAKE_SOURCE_DIR}/include>
                                                          $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
set_target_properties(thinkproprio_shared PROPERTIES
  OUTPUT_NAME thinkproprio EXPORT_NAME thinkproprio LINKER_LANGUAGE CXX
  VERSION ${PROJECT_VERSION} SOVERSION ${TP_ABI_VERSION}
  LIBRARY_OUTPUT_DIRECTORY ${TP_LIBRARY_DIR} LINK_DEPENDS ${TP_VERSION_SCRIPT})

add_library(thinkproprio_static STATIC ${TP_LIBRARY_OBJECTS})
set_target_properties(thinkproprio_static PROPERTIES OUTPUT_NAME thinkproprio ARCHIVE_OUTPUT_DIRECTORY ${TP_LIBRARY_DIR})

# ---- install
install(FILES ${CMAKE_SOURCE_DIR}/include/thinkproprio.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS thinkproprio_shared EXPORT thinkproprioTargets
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR} NAMELINK_COMPONENT Development)
install(TARGETS thinkproprio_static ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(TARGETS thinkproprio RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# The Python module: PREFIX/lib/python3/dist-packages/thinkproprio (Debian's layout; PYTHONPATH for another prefix),
# which finds the library at PREFIX/lib (python/thinkproprio/__init__.py).
install(DIRECTORY ${CMAKE_SOURCE_DIR}/python/thinkproprio DESTINATION lib/python3/dist-packages
  FILES_MATCHING PATTERN "*.py" PATTERN "__pycache__" EXCLUDE)

set(TP_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/thinkproprio)
install(EXPORT thinkproprioTargets NAMESPACE thinkproprio:: DESTINATION ${TP_CMAKE_DIR})
configure_package_config_file(${CMAKE_CURRENT_LIST_DIR}/thinkproprioConfig.cmake.in
  ${CMAKE_BINARY_DIR}/package/thinkproprioConfig.cmake INSTALL_DESTINATION ${TP_CMAKE_DIR})
# 0.x: a new minor version may change the API, so only the same major.minor is compatible.
write_basic_package_version_file(${CMAKE_BINARY_DIR}/package/thinkproprioConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_BINARY_DIR}/package/thinkproprioConfig.cmake
              ${CMAKE_BINARY_DIR}/package/thinkproprioConfigVersion.cmake DESTINATION ${TP_CMAKE_DIR})

# pkg-config: prefix found from the .pc file's own folder, so the installed tree can move.
file(RELATIVE_PATH TP_PC_TO_PREFIX /root/${CMAKE_INSTALL_LIBDIR}/pkgconfig /root)
string(REGEX REPLACE "/$" "" TP_PC_TO_PREFIX "${TP_PC_TO_PREFIX}")
set(TP_PC_LIBS_PRIVATE "")
foreach(name ${TP_STATIC_LINK_NAMES})
  if(name MATCHES "^-")
    string(APPEND TP_PC_LIBS_PRIVATE " ${name}")
  else()
    string(APPEND TP_PC_LIBS_PRIVATE " -l${name}")
  endif()
endforeach()
string(STRIP "${TP_PC_LIBS_PRIVATE}" TP_PC_LIBS_PRIVATE)
configure_file(${CMAKE_CURRENT_LIST_DIR}/thinkproprio.pc.in ${CMAKE_BINARY_DIR}/package/thinkproprio.pc @ONLY)
install(FILES ${CMAKE_BINARY_DIR}/package/thinkproprio.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
