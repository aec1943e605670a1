# voxeld-client: the command line of the REST API, on httplib's client. No LibTorch: it builds in seconds.
add_executable(voxeld-client main.cpp api.cpp table1.cpp track.cpp)
target_link_libraries(voxeld-client PRIVATE PkgConfig::HTTPLIB nlohmann_json::nlohmann_json CLI11::CLI11
                      voxeld_warnings)
