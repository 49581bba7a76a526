# pointfusion: one Python extension module, pointfusion._C, holding every op's CPU kernels and, when the
# installed torch has CUDA, the CUDA kernels. The build rules: docs/build.md.
cmake_minimum_required(VERSION 3.28)  # CUDA 13's CCCL layout needs >= 3.28
if(NOT SKBUILD_PROJECT_NAME)  # plain `cmake -S .` (tests, IDEs)
  set(SKBUILD_PROJECT_NAME pointfusion)
endif()
project(${SKBUILD_PROJECT_NAME} LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)  # torch >= 2.14 headers need C++20; older torch builds fine with it
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)

# ---- torch: ask the interpreter we build for (never a torch from an isolated build env) ----------------------
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import torch; print(torch.utils.cmake_prefix_path); print(torch.__version__); print(torch.version.cuda or '')"
  OUTPUT_VARIABLE _pf_torch_out ERROR_VARIABLE _pf_torch_err RESULT_VARIABLE _pf_torch_rc
  OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT _pf_torch_rc EQUAL 0)
  message(FATAL_ERROR
    "pointfusion: cannot import torch from ${Python_EXECUTABLE}.\n"
    "pointfusion's C++ ops are compiled against one torch version and must be built against the torch that will "
    "run them, so torch is not a build requirement. Install torch first, then build without isolation:\n"
    "    pip install torch && pip install --no-build-isolation -e .\n"
    "(or run `make setup`). Python said:\n${_pf_torch_err}")
endif()
string(REPLACE "\n" ";" _pf_torch_out "${_pf_torch_out}")
list(GET _pf_torch_out 0 PF_TORCH_CMAKE_PREFIX)
list(GET _pf_torch_out 1 PF_TORCH_VERSION)
list(LENGTH _pf_torch_out _pf_n)
set(PF_TORCH_CUDA "")
if(_pf_n GREATER 2)
  list(GET _pf_torch_out 2 PF_TORCH_CUDA)
endif()
list(APPEND CMAKE_PREFIX_PATH "${PF_TORCH_CMAKE_PREFIX}")

# ---- CUDA exactly when the installed torch has it (docs/build.md), never because nvcc exists ----------------
set(PF_WITH_CUDA OFF)
set(PF_CUDA_ARCHITECTURES "")
if(PF_TORCH_CUDA)
  set(PF_WITH_CUDA ON)
  if(NOT TORCH_CUDA_ARCH_LIST)
    set(TORCH_CUDA_ARCH_LIST "8.0;9.0")
  endif()
  # "8.0;9.0", "8.0 9.0+PTX", "9.0a" -> 80-real;90-real;90-virtual
  string(REPLACE " " ";" _pf_archs "${TORCH_CUDA_ARCH_LIST}")
  foreach(_a IN LISTS _pf_archs)
    if(_a MATCHES "^([0-9]+)\\.([0-9]+a?)(\\+PTX)?$")
      list(APPEND PF_CUDA_ARCHITECTURES "${CMAKE_MATCH_1}${CMAKE_MATCH_2}-real")
      if(CMAKE_MATCH_3)
        list(APPEND PF_CUDA_ARCHITECTURES "${CMAKE_MATCH_1}${CMAKE_MATCH_2}-virtual")
      endif()
    elseif(NOT _a STREQUAL "")
      message(FATAL_ERROR "pointfusion: cannot parse TORCH_CUDA_ARCH_LIST entry '${_a}' (expected e.g. 8.0, 9.0+PTX)")
    endif()
  endforeach()
  set(CMAKE_CUDA_ARCHITECTURES "${PF_CUDA_ARCHITECTURES}")
  enable_language(CUDA)
  find_package(CUDAToolkit REQUIRED)
  # torch's config runs the legacy FindCUDA, which guesses the toolkit root from nvcc's path: wrong when nvcc
  # is a symlink (e.g. /usr/local/bin/nvcc). Point it at the toolkit CUDAToolkit found.
  if(NOT CUDA_TOOLKIT_ROOT_DIR)
    get_filename_component(_pf_cuda_root "${CUDAToolkit_BIN_DIR}" DIRECTORY)
    set(CUDA_TOOLKIT_ROOT_DIR "${_pf_cuda_root}" CACHE PATH "CUDA toolkit root (for torch's FindCUDA)")
  endif()
endif()

# Torch's CMake config rewrites the CUDA arch/flag variables: save and restore them around it.
set(_pf_saved_cuda_flags "${CMAKE_CUDA_FLAGS}")
set(_pf_saved_cuda_archs "${CMAKE_CUDA_ARCHITECTURES}")
find_package(Torch CONFIG REQUIRED)
set(CMAKE_CUDA_FLAGS "${_pf_saved_cuda_flags}")
set(CMAKE_CUDA_ARCHITECTURES "${_pf_saved_cuda_archs}")

execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import pybind11; print(pybind11.get_cmake_dir())"
  OUTPUT_VARIABLE _pf_pybind11_dir OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
set(PYBIND11_FINDPYTHON ON)
find_package(pybind11 CONFIG REQUIRED HINTS "${_pf_pybind11_dir}")

# ---- sources ----------------------------------------------------------------------------------------------------
file(GLOB PF_CPU_SOURCES CONFIGURE_DEPENDS csrc/*.cpp csrc/cpu/*.cpp)
pybind11_add_module(_C MODULE ${PF_CPU_SOURCES})
target_include_directories(_C PRIVATE csrc/include)
target_link_libraries(_C PRIVATE ${TORCH_LIBRARIES})
# -ffp-contract=off: no fused multiply-adds on the CPU, so results are bit-identical to the references on every
# architecture (x86-64 never fuses without -mfma; aarch64 would).
target_compile_options(_C PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wno-unused-function -ffp-contract=off>)

if(PF_WITH_CUDA)
  # Kernels (.cu) see only CUDA headers and csrc/include: no ATen/c10/torch (docs/build.md). They are a
  # separate static library so torch's CUDA flags never reach them.
  file(GLOB PF_CUDA_KERNELS CONFIGURE_DEPENDS csrc/cuda/*.cu)
  add_library(pf_cuda_kernels STATIC ${PF_CUDA_KERNELS})
  target_include_directories(pf_cuda_kernels PRIVATE csrc/include)
  set_target_properties(pf_cuda_kernels PROPERTIES
    CUDA_ARCHITECTURES "${PF_CUDA_ARCHITECTURES}" CUDA_STANDARD 17 POSITION_INDEPENDENT_CODE ON)
  target_compile_options(pf_cuda_kernels PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:-lineinfo>)
  target_link_libraries(pf_cuda_kernels PUBLIC CUDA::cudart)
  # Torch-facing CUDA glue (guards, streams, allocation, TORCH_LIBRARY_IMPL(..., CUDA)) is plain C++.
  file(GLOB PF_CUDA_GLUE CONFIGURE_DEPENDS csrc/cuda/*_cuda.cpp)
  target_sources(_C PRIVATE ${PF_CUDA_GLUE})
  target_link_libraries(_C PRIVATE pf_cuda_kernels CUDA::cudart)
  target_compile_definitions(_C PRIVATE PF_WITH_CUDA)
  set(PF_CUDA_VERSION "${CMAKE_CUDA_COMPILER_VERSION}")
else()
  set(PF_CUDA_VERSION "")
endif()

# Build facts for pointfusion.info() and the import-time torch version check.
set(PF_WITH_CUDA_PY False)
if(PF_WITH_CUDA)
  set(PF_WITH_CUDA_PY True)
endif()
string(REPLACE ";" "\", \"" PF_CUDA_ARCHS_PY "${PF_CUDA_ARCHITECTURES}")
if(PF_CUDA_ARCHS_PY)
  set(PF_CUDA_ARCHS_PY "\"${PF_CUDA_ARCHS_PY}\"")
endif()
configure_file(pointfusion/_build_config.py.in "${CMAKE_CURRENT_BINARY_DIR}/_build_config.py" @ONLY)

install(TARGETS _C LIBRARY DESTINATION pointfusion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/_build_config.py" DESTINATION pointfusion)
