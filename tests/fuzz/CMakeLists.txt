# libFuzzer targets: one a parser of untrusted input, each linked with -fsanitize=fuzzer on top of the ASan + UBSan
# build (VOXELD_FUZZ in the top-level CMakeLists.txt). scripts/fuzz.sh builds and runs them.
get_filename_component(VOXELD_SHARED_DIR "${PROJECT_SOURCE_DIR}/../shared" ABSOLUTE)
set(VOXELD_FUZZERS kitti_bin labels results calib pcd ply config checkpoint checkpoint_pickle)  # the two requests below
add_custom_target(voxeld_fuzzers)
foreach(name ${VOXELD_FUZZERS})
  add_executable(fuzz_${name} ${name}_fuzz.cpp)
  target_include_directories(fuzz_${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(fuzz_${name} PRIVATE voxeld_model voxeld_warnings)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  add_dependencies(voxeld_fuzzers fuzz_${name})
endforeach()

# The requests: the server's own parsing compiled in (voxeld_http would bring the networks and LibTorch): the job
# request (jobs/job_spec.cpp), the detection request (http/requests.cpp, on httplib's Request), and any JSON body
# as the routes parse and walk it (both).
foreach(name job_request detect_request json_body)
  if(name STREQUAL job_request)
    set(parser ${PROJECT_SOURCE_DIR}/server/jobs/job_spec.cpp)
  elseif(name STREQUAL detect_request)
    set(parser ${PROJECT_SOURCE_DIR}/server/http/requests.cpp)
  else()
    set(parser ${PROJECT_SOURCE_DIR}/server/http/requests.cpp ${PROJECT_SOURCE_DIR}/server/jobs/job_spec.cpp)
  endif()
  add_executable(fuzz_${name} ${name}_fuzz.cpp ${parser} ${PROJECT_SOURCE_DIR}/server/http/data_roots.cpp
                 ${PROJECT_SOURCE_DIR}/server/http/api_error.cpp)
  target_include_directories(fuzz_${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/server)
  target_compile_definitions(fuzz_${name} PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}")
  target_link_libraries(fuzz_${name} PRIVATE voxeld_model voxeld_warnings nlohmann_json::nlohmann_json
                        PkgConfig::HTTPLIB)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  add_dependencies(voxeld_fuzzers fuzz_${name})
endforeach()
