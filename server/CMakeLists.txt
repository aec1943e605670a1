# Formatting of library results for the HTTP edge and the CLI's --json: the only place JSON is built.
add_library(voxeld_format STATIC
  format/detections_json.cpp
  format/eval_json.cpp
)
target_include_directories(voxeld_format PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(voxeld_format PUBLIC voxeld_model nlohmann_json::nlohmann_json PRIVATE voxeld_warnings)

# The HTTP service. The contract is embedded so /openapi.yaml serves exactly the file in openapi/.
file(READ ${PROJECT_SOURCE_DIR}/openapi/openapi.yaml VOXELD_OPENAPI_YAML)
configure_file(http/openapi_embed.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/openapi_embed.cpp @ONLY)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/http/docs.html VOXELD_DOCS_HTML)
configure_file(http/docs_embed.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/docs_embed.cpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/openapi/openapi.yaml
                                                                ${CMAKE_CURRENT_SOURCE_DIR}/http/docs.html)
add_library(voxeld_http STATIC
  http/api_error.cpp
  http/data_roots.cpp
  http/job_routes.cpp
  http/openapi_json.cpp
  http/server.cpp
  jobs/job_manager.cpp
  jobs/job_spec.cpp
  jobs/job_store.cpp
  service/metrics.cpp
  service/model_service.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/openapi_embed.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/docs_embed.cpp
)
target_include_directories(voxeld_http PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(voxeld_http PRIVATE VOXELD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(voxeld_http PUBLIC voxeld_format voxeld_net PkgConfig::HTTPLIB
                      PRIVATE voxeld_warnings SQLite::SQLite3 yaml-cpp)

add_executable(voxeld
  main.cpp
  cli/job_progress.cpp
  cli/serve_command.cpp
  cli/detect_command.cpp
  cli/pseudo_label_command.cpp
  cli/eval_command.cpp
  cli/export_command.cpp
  cli/render_command.cpp
  cli/simulate_command.cpp
  cli/train_command.cpp
)
target_include_directories(voxeld PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(voxeld PRIVATE voxeld_model voxeld_net voxeld_format voxeld_http voxeld_warnings CLI11::CLI11)
