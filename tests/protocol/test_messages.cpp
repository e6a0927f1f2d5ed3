// The protocol's message codec: an error body from anything, goniod or not, decodes without
// throwing; fields of the wrong type read as absent.
#include <gtest/gtest.h>

#include <fstream>
#include <iterator>
#include <set>
#include <string>

#include <nlohmann/json.hpp>

#include "gonio/protocol/messages.hpp"

namespace gp = gonio::protocol;
using nlohmann::json;

// kErrorCodes is the enum's own list (messages.cpp fails to build on a code missing from it).
TEST(ErrorMessage, RoundTripsEveryCode) {
  std::set<std::string> names;
  for (gp::ErrorCode c : gp::kErrorCodes) {
    SCOPED_TRACE(gp::to_string(c));
    const gp::ErrorMessage e{c, "what to do next"};
    const auto back = gp::error_from_json(gp::to_json(e));
    ASSERT_TRUE(back.has_value());
    EXPECT_EQ(back->code, c);
    EXPECT_EQ(back->message, "what to do next");
    EXPECT_TRUE(names.insert(gp::to_string(c)).second) << "two codes share a name";
  }
}

// Each code's name and HTTP status are the ones docs/api.md's error table promises clients.
TEST(ErrorMessage, EveryCodeIsInTheApiDocsTable) {
  std::ifstream in(std::string(GONIO_SOURCE_DIR) + "/docs/api.md");
  ASSERT_TRUE(in) << "cannot read docs/api.md";
  const std::string doc((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  for (gp::ErrorCode c : gp::kErrorCodes) {
    const std::string row = "| " + std::to_string(gp::http_status(c)) + " | `" + gp::to_string(c) + "` |";
    EXPECT_NE(doc.find(row), std::string::npos) << "docs/api.md has no row " << row;
  }
}

// The fuzz smoke found {"error": {"code": 5555555555554.58}}: value("code", ...) threw
// nlohmann's type_error (tests/fuzz_regressions/protocol_decoder/error-code-a-number).
TEST(ErrorMessage, FieldsOfAnotherTypeReadAsAbsent) {
  for (const char* body : {R"({"error": {"code": 5555555555554.58}})", R"({"error": {"code": null, "message": 7}})",
                           R"({"error": {"code": ["conflict"], "message": {"a": 1}}})", R"({"error": {}})"}) {
    SCOPED_TRACE(body);
    std::optional<gp::ErrorMessage> e;
    ASSERT_NO_THROW(e = gp::error_from_json(json::parse(body)));
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ(e->code, gp::ErrorCode::internal);
    EXPECT_EQ(e->message, "");
  }
  EXPECT_EQ(gp::error_from_json(json::parse(R"({"error": {"code": "conflict", "message": 3}})"))->code,
            gp::ErrorCode::conflict);
  EXPECT_FALSE(gp::error_from_json(json::parse(R"({"error": "text"})")).has_value());
}
