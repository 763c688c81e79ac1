# Standalone planner for the problem "@PROBLEM@" (exported by toolkit.codegen.export).
# Needs a C99 compiler and CMake only: the CasADi-generated kernels are self-contained.
#
#   cmake -S . -B build && cmake --build build && ./build/planner_example
#
# Options: -DTK_SANITIZE=ON   build everything with -fsanitize=address,undefined -O1 -g (GCC, Clang)
#          -DTK_COUNT_ALLOCS=ON|OFF  count heap calls during the solve in the example (GNU ld --wrap;
#                                    default ON on Linux)
cmake_minimum_required(VERSION 3.13)
project(@PROJECT@ C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

option(TK_SANITIZE "build with -fsanitize=address,undefined" OFF)
if(CMAKE_SYSTEM_NAME STREQUAL "Linux")
  set(_tk_count_default ON)
else()
  set(_tk_count_default OFF)
endif()
option(TK_COUNT_ALLOCS "count heap calls during the solve in planner_example (-Wl,--wrap)" ${_tk_count_default})

if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  # -O3 as the toolkit's own build; no -march=native and no FMA contraction, so that the arithmetic
  # rounds like the toolkit's (and NumPy's); never -ffast-math. The sanitizer build uses -O1 -g (it
  # compiles 3x faster; without -ffast-math the optimisation level does not change the rounding).
  if(TK_SANITIZE)
    add_compile_options(-O1 -g -ffp-contract=off -fno-omit-frame-pointer -fsanitize=address,undefined
                        -fno-sanitize-recover=all)
    add_link_options(-fsanitize=address,undefined)
  else()
    add_compile_options(-O3 -ffp-contract=off)
  endif()
elseif(MSVC)
  add_compile_options(/O2 /fp:precise)
endif()

# the solver: generated kernels + hand-written core + the planner.h API
add_library(tk_planner STATIC
  src/problem/tk_kernels.c
  src/problem/tk_dynamics.c
  src/problem/tk_robot.c
@CORE_SOURCES@
  src/planner.c)
target_include_directories(tk_planner PUBLIC src src/problem)
if(UNIX)
  target_link_libraries(tk_planner PUBLIC m)
endif()
@COARSE_CMAKE@
# the exported problem's data (problem_data.h): optional for applications with their own data
add_library(tk_problem_data STATIC src/problem_data.c)
target_link_libraries(tk_problem_data PUBLIC tk_planner)

add_executable(planner_example main.c)
target_link_libraries(planner_example PRIVATE tk_problem_data tk_planner)
if(TK_COUNT_ALLOCS)
  target_sources(planner_example PRIVATE alloc_count.c)
  target_compile_definitions(planner_example PRIVATE TK_COUNT_ALLOCS=1)
  target_link_options(planner_example PRIVATE
    "LINKER:--wrap=malloc" "LINKER:--wrap=calloc" "LINKER:--wrap=realloc" "LINKER:--wrap=posix_memalign"
    "LINKER:--wrap=free")
endif()
