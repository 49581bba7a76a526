// The Python module pointfusion._C. Loading it runs the static TORCH_LIBRARY registrations of every op; its
// own Python surface is only the build facts that pointfusion.info() reports.
#include <pybind11/pybind11.h>

#include <string>

namespace py = pybind11;

PYBIND11_MODULE(_C, m) {
  m.doc() = "pointfusion compiled ops (registered as torch.ops.pointfusion.*)";
  m.def("build_info", [] {
    py::dict info;
#ifdef PF_WITH_CUDA
    info["cuda"] = true;
#else
    info["cuda"] = false;
#endif
#if defined(__clang__)
    info["cxx"] = std::string("clang ") + __clang_version__;
#elif defined(__GNUC__)
    info["cxx"] = std::string("gcc ") + __VERSION__;
#endif
    info["cplusplus"] = static_cast<long>(__cplusplus);
    return info;
  });
}
