#include "gonio/protocol/version.hpp"
