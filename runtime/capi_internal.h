// What the C API's source files share: the error convention (status code + last-error text of the context, or of
// the calling thread) and access to a model handle's contents.
#pragma once
#include <string>

#include "thinkproprio.h"

namespace tp {
class Model;
}

namespace tp_capi {

// Stores msg in *slot (a context's error; may be NULL) and in the calling thread's last error, logs it, returns s.
tp_status set_error(std::string* slot, tp_status s, const std::string& msg);
const tp::Model* model_of(const tp_model* model);

}  // namespace tp_capi
