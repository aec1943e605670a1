# Formatting of library results for the HTTP edge and the CLI's --json: the only place JSON is built.
add_library(voxeld_format STATIC
  format/detections_json.cpp
  format/eval_json.cpp
)
target_include_directories(voxeld_format PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(voxeld_format PUBLIC voxeld_model nlohmann_json::nlohmann_json PRIVATE voxeld_warnings)

add_executable(voxeld
  main.cpp
  cli/detect_command.cpp
  cli/eval_command.cpp
  cli/render_command.cpp
  cli/simulate_command.cpp
  cli/train_command.cpp
)
target_include_directories(voxeld PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(voxeld PRIVATE voxeld_model voxeld_net voxeld_format voxeld_warnings CLI11::CLI11)
