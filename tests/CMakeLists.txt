find_package(GTest REQUIRED)
include(GoogleTest)

# Tests find the real KITTI frames at ../shared beside the checkout and skip with a message where it is absent.
get_filename_component(VOXELD_SHARED_DIR "${PROJECT_SOURCE_DIR}/../shared" ABSOLUTE)

add_executable(voxeld_unit_tests
  unit/text_test.cpp
  unit/point_cloud_test.cpp
  unit/calib_test.cpp
  unit/label_test.cpp
  unit/box3d_test.cpp
  unit/dataset_test.cpp
  unit/real_kitti_test.cpp
  unit/render_test.cpp
  unit/iou_test.cpp
  unit/kitti_eval_test.cpp
  unit/sim_test.cpp
  unit/detector_test.cpp
  unit/job_store_test.cpp
  unit/roi_targets_test.cpp
  unit/sim_to_real_test.cpp
  unit/distributed_options_test.cpp
  unit/zip_archive_test.cpp
  unit/torch_pickle_test.cpp
  unit/image_header_test.cpp
  unit/surround_geometry_test.cpp
  unit/box_fusion_test.cpp
  unit/chunk_framing_test.cpp
  unit/tracking_eval_test.cpp
  unit/tracker_test.cpp
  ${PROJECT_SOURCE_DIR}/server/jobs/job_store.cpp
  ${PROJECT_SOURCE_DIR}/server/jobs/sql_database.cpp
  ${PROJECT_SOURCE_DIR}/server/http/chunk_framing.cpp
)
target_include_directories(voxeld_unit_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/server)
target_compile_definitions(voxeld_unit_tests PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                     VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(voxeld_unit_tests PRIVATE voxeld_model voxeld_warnings GTest::gtest_main nlohmann_json::nlohmann_json
                      SQLite::SQLite3 PostgreSQL::PostgreSQL ZLIB::ZLIB)
gtest_discover_tests(voxeld_unit_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

# The networks (LibTorch): kept out of the sanitizer build, whose unit tests stay torch-free.
add_executable(voxeld_net_tests unit/network_test.cpp unit/sparse_ops_test.cpp unit/inference_test.cpp
               unit/train_kernels_test.cpp unit/surround_test.cpp)
target_include_directories(voxeld_net_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_include_directories(voxeld_net_tests SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
target_compile_definitions(voxeld_net_tests PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                    VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(voxeld_net_tests PRIVATE voxeld_net voxeld_warnings GTest::gtest_main ${TORCH_LIBRARIES})
gtest_discover_tests(voxeld_net_tests PROPERTIES LABELS net DISCOVERY_TIMEOUT 120)

# Black-box tests of the voxeld binary itself, and of the real server (and voxeld-client) over loopback.
function(voxeld_integration_test name source)
  add_executable(${name} ${source})
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                             VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                             VOXELD_BINARY="$<TARGET_FILE:voxeld>"
                                             VOXELD_CLIENT="$<TARGET_FILE:voxeld-client>")
  target_link_libraries(${name} PRIVATE voxeld_model voxeld_warnings GTest::gtest_main nlohmann_json::nlohmann_json
                        PkgConfig::HTTPLIB)
  add_dependencies(${name} voxeld voxeld-client)
  gtest_discover_tests(${name} PROPERTIES LABELS integration DISCOVERY_TIMEOUT 60)
endfunction()
voxeld_integration_test(voxeld_cli_tests integration/cli_test.cpp)
voxeld_integration_test(voxeld_server_tests integration/server_test.cpp)
voxeld_integration_test(voxeld_streams_tests integration/streams_test.cpp)
voxeld_integration_test(voxeld_jobs_tests integration/jobs_test.cpp)
# Replicas sharing one job store: a real PostgreSQL server the test starts (libpq to make its database).
voxeld_integration_test(voxeld_cluster_tests integration/cluster_test.cpp)
target_link_libraries(voxeld_cluster_tests PRIVATE PostgreSQL::PostgreSQL)
voxeld_integration_test(voxeld_client_tests integration/client_test.cpp)
voxeld_integration_test(voxeld_models_tests integration/models_test.cpp)
# Hostile clients (issue 29): nesting, chunked bodies, slow bodies, image bombs, queue caps; a PNG bomb made with zlib.
voxeld_integration_test(voxeld_hardening_tests integration/hardening_test.cpp)
target_link_libraries(voxeld_hardening_tests PRIVATE ZLIB::ZLIB)
# The third probe (issue 45): crafted checkpoints, smuggling, header floods, thread and memory limits.
voxeld_integration_test(voxeld_hardening3_tests integration/hardening3_test.cpp)
target_link_libraries(voxeld_hardening3_tests PRIVATE ZLIB::ZLIB)
# Data-parallel training: the CLI's ranks as processes, their checkpoints compared with LibTorch.
voxeld_integration_test(voxeld_distributed_tests integration/distributed_test.cpp)
target_include_directories(voxeld_distributed_tests SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
target_link_libraries(voxeld_distributed_tests PRIVATE voxeld_net ${TORCH_LIBRARIES})

if(VOXELD_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_executable(voxeld_bench bench/io_bench.cpp)
  target_include_directories(voxeld_bench PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(voxeld_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}")
  target_link_libraries(voxeld_bench PRIVATE voxeld_model voxeld_warnings benchmark::benchmark)
  add_executable(voxeld_eval_bench bench/eval_bench.cpp)
  target_include_directories(voxeld_eval_bench PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(voxeld_eval_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                       VOXELD_BINARY="$<TARGET_FILE:voxeld>")
  target_link_libraries(voxeld_eval_bench PRIVATE voxeld_model voxeld_warnings benchmark::benchmark)
  add_dependencies(voxeld_eval_bench voxeld)
  add_executable(voxeld_tracking_bench bench/tracking_bench.cpp)
  target_compile_definitions(voxeld_tracking_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                           VOXELD_BINARY="$<TARGET_FILE:voxeld>")
  target_link_libraries(voxeld_tracking_bench PRIVATE voxeld_model voxeld_warnings benchmark::benchmark)
  add_dependencies(voxeld_tracking_bench voxeld)
  add_executable(voxeld_sim_bench bench/sim_bench.cpp)
  target_link_libraries(voxeld_sim_bench PRIVATE voxeld_model voxeld_warnings benchmark::benchmark)
  add_executable(voxeld_detector_bench bench/detector_bench.cpp)
  target_compile_definitions(voxeld_detector_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                           VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_link_libraries(voxeld_detector_bench PRIVATE voxeld_net voxeld_warnings benchmark::benchmark)
  add_executable(voxeld_load_bench bench/load_bench.cpp)
  target_include_directories(voxeld_load_bench PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(voxeld_load_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                       VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                       VOXELD_BINARY="$<TARGET_FILE:voxeld>")
  target_link_libraries(voxeld_load_bench PRIVATE voxeld_net voxeld_warnings PkgConfig::HTTPLIB
                        nlohmann_json::nlohmann_json)
  add_dependencies(voxeld_load_bench voxeld)
  add_executable(voxeld_train_bench bench/train_bench.cpp)
  target_include_directories(voxeld_train_bench PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(voxeld_train_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                        VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                        VOXELD_BINARY="$<TARGET_FILE:voxeld>")
  target_link_libraries(voxeld_train_bench PRIVATE voxeld_warnings)
  add_dependencies(voxeld_train_bench voxeld)
  # The long training checks (bench/long_checks.sh): GoogleTest assertions, run as a benchmark, not by ctest.
  add_executable(voxeld_long_checks bench/long_checks.cpp)
  target_include_directories(voxeld_long_checks PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_include_directories(voxeld_long_checks SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  target_compile_definitions(voxeld_long_checks PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                        VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_link_libraries(voxeld_long_checks PRIVATE voxeld_net voxeld_warnings GTest::gtest_main ${TORCH_LIBRARIES})
  # The job store on SQLite and on a PostgreSQL server it starts: submissions, claims, detect latency beside them.
  add_executable(voxeld_jobs_bench bench/jobs_bench.cpp ${PROJECT_SOURCE_DIR}/server/jobs/job_store.cpp
                                   ${PROJECT_SOURCE_DIR}/server/jobs/sql_database.cpp)
  target_include_directories(voxeld_jobs_bench PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/server)
  target_compile_definitions(voxeld_jobs_bench PRIVATE VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                       VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                       VOXELD_BINARY="$<TARGET_FILE:voxeld>")
  target_link_libraries(voxeld_jobs_bench PRIVATE voxeld_model voxeld_warnings PkgConfig::HTTPLIB
                        nlohmann_json::nlohmann_json SQLite::SQLite3 PostgreSQL::PostgreSQL)
  add_dependencies(voxeld_jobs_bench voxeld)
  # Not in the `bench` target: it runs for half an hour (VOXELD_SOAK_MINUTES).
  add_executable(voxeld_soak_bench bench/soak_bench.cpp)
  target_include_directories(voxeld_soak_bench PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(voxeld_soak_bench PRIVATE VOXELD_SHARED_DIR="${VOXELD_SHARED_DIR}"
                                                       VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                                       VOXELD_BINARY="$<TARGET_FILE:voxeld>")
  target_link_libraries(voxeld_soak_bench PRIVATE voxeld_warnings PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
  add_dependencies(voxeld_soak_bench voxeld)
  add_custom_target(bench COMMAND voxeld_bench COMMAND voxeld_eval_bench COMMAND voxeld_sim_bench
                    COMMAND voxeld_detector_bench COMMAND voxeld_load_bench COMMAND voxeld_train_bench
                    COMMAND voxeld_tracking_bench COMMAND voxeld_jobs_bench
                    DEPENDS voxeld_bench voxeld_eval_bench voxeld_sim_bench voxeld_detector_bench voxeld_load_bench
                            voxeld_train_bench voxeld_tracking_bench voxeld_jobs_bench
                    USES_TERMINAL)
endif()

# The voxeld front loads none of LibTorch, PCL and OpenCV (their start is what it exists to avoid): none is a
# library it needs (a static front needs none at all), and none of their code or references is in it.
add_test(NAME front.loads_no_network_or_image_libraries
         COMMAND sh -c "nm -C \"$1\" | grep -q ' main$' && ! readelf -d \"$1\" | grep -E 'NEEDED.*(libtorch|libc10|libpcl|libopencv)' && ! nm -C \"$1\" | grep -E ' (c10|at|torch|pcl|cv)::' | head -3 | grep ."
                 front $<TARGET_FILE:voxeld>)
set_tests_properties(front.loads_no_network_or_image_libraries PROPERTIES LABELS integration)

# The contract (openapi/openapi.yaml valid; real responses of every route match it), the docs page in a real
# browser and docker/kubernetes.yaml against Kubernetes' schemas: Node.js tools from tests/contract/package.json,
# installed by scripts/install-deps.sh --with-test-tools.
# Without them these tests are reported as skipped, with the reason.
set(VOXELD_CONTRACT_DIR ${PROJECT_SOURCE_DIR}/tests/contract)
foreach(check validate responses docs_page viewer_page kubernetes)
  add_test(NAME contract.${check}
           COMMAND bash ${VOXELD_CONTRACT_DIR}/run.sh ${check}.mjs
           WORKING_DIRECTORY ${VOXELD_CONTRACT_DIR})
  set_tests_properties(contract.${check} PROPERTIES LABELS contract SKIP_RETURN_CODE 77 TIMEOUT 600
                       ENVIRONMENT "VOXELD_BINARY=$<TARGET_FILE:voxeld>")
endforeach()

# The README's server examples, run as written against the real server.
add_test(NAME readme.server_examples COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/integration/readme_examples.sh)
set_tests_properties(readme.server_examples PROPERTIES LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 600)

# The layers of model/ point down only (scripts/check-layers.sh).
add_test(NAME layers.point_down COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/check-layers.sh)
set_tests_properties(layers.point_down PROPERTIES LABELS unit)

# The README's first screen as written (a simulated frame: no ../shared needed), and the docs' rules.
add_test(NAME readme.quickstart COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/integration/quickstart.sh)
set_tests_properties(readme.quickstart PROPERTIES LABELS integration TIMEOUT 300)
add_test(NAME docs.commands_and_words COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/check-docs.sh)
set_tests_properties(docs.commands_and_words PROPERTIES LABELS unit)
