# The layer table: which folder may include which. The one source of truth for the README's layout table; read by
# CMakeLists.txt (one target per library folder, linked only to the folders it may use) and by
# cmake/check_layers.cmake (which fails the build when a file includes a folder its row does not list).
#
# TP_LAYER_USES_<folder>: the project folders <folder> may include besides itself; ALL means every folder.
# A folder's own files always may include each other. Includes are written from the repository root
# ("runtime/model.h"); "../" is refused. A folder not listed here is not checked and not built: add a row.
#
# base <- formats <- kernels <- runtime <- converter <- tools, and include/ (the C header) on top of the runtime;
# analysis/ (episodes, overlays) sits above the runtime beside the converter, used by the tools; shield/ (the safety
# shield) sits on formats, beside the kernels, below the runtime (whose C API wraps it); server/ (`thinkproprio serve`)
# uses only the C API (include/), linked through the runtime that implements it.
set(TP_LAYER_FOLDERS base formats kernels shield runtime converter analysis server tools tests examples include fuzz)

set(TP_LAYER_USES_base      "")
set(TP_LAYER_USES_formats   base)
set(TP_LAYER_USES_kernels   base formats)
set(TP_LAYER_USES_shield    base formats)
set(TP_LAYER_USES_runtime   base formats kernels shield include)
set(TP_LAYER_USES_converter base formats kernels runtime shield)
set(TP_LAYER_USES_analysis  base formats kernels runtime)
set(TP_LAYER_USES_server    include runtime)
set(TP_LAYER_USES_tools     ALL)
set(TP_LAYER_USES_tests     ALL)
set(TP_LAYER_USES_examples  include)
set(TP_LAYER_USES_include   "")
set(TP_LAYER_USES_fuzz      ALL)
