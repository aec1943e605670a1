add_executable(voxeld
  main.cpp
  cli/render_command.cpp
)
target_include_directories(voxeld PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(voxeld PRIVATE voxeld_model voxeld_warnings CLI11::CLI11)
