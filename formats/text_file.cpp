#include "formats/text_file.h"

#include <fstream>
#include <sstream>

#include "base/error.h"

namespace tp {

std::string read_text_file(const std::string& path, const std::string& what) {
    std::ifstream f(path, std::ios::binary);
    if (!f) fail(what, " ", path, ": cannot open");
    std::ostringstream os;
    os << f.rdbuf();
    if (f.bad()) fail(what, " ", path, ": read error");
    return os.str();
}

}  // namespace tp
