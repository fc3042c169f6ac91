# The examples as a project of their own, built against an installed thinkproprio:
#   cmake -S examples -B build-examples -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build-examples
# (-DTHINKPROPRIO_STATIC=ON links libthinkproprio.a instead of the shared library.)
cmake_minimum_required(VERSION 3.20)
project(thinkproprio_examples C CXX)

find_package(thinkproprio 0.1 CONFIG REQUIRED)
find_package(Threads REQUIRED)
option(THINKPROPRIO_STATIC "link libthinkproprio.a" OFF)
if(THINKPROPRIO_STATIC)
  set(tp_lib thinkproprio::thinkproprio_static)
else()
  set(tp_lib thinkproprio::thinkproprio)
endif()

add_executable(predict predict.c)
target_link_libraries(predict PRIVATE ${tp_lib})

add_executable(two_threads two_threads.cpp)
target_link_libraries(two_threads PRIVATE ${tp_lib} Threads::Threads)
