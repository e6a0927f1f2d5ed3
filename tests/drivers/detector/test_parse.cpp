// The strict reply parsers of the SCPI detector driver (the fuzz target's functions).
#include <gtest/gtest.h>

#include <string>

#include "gonio/drivers/scpi_detector.hpp"

using gonio::drivers::ErrorKind;
using gonio::drivers::parse_range_list;
using gonio::drivers::parse_reading;

TEST(ParseReading, AcceptsTheDocumentedForm) {
  auto reading = parse_reading("1.234560e-07,2,0", 7);
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_DOUBLE_EQ(reading->value, 1.23456e-7);
  EXPECT_EQ(reading->range, 2);
  EXPECT_FALSE(reading->overload);

  auto overload = parse_reading("2.000000e-07,2,1", 7);
  ASSERT_TRUE(overload.ok());
  EXPECT_TRUE(overload->overload);

  auto negative = parse_reading("-3.5e-13,0,0", 7);  // noise around zero is signed
  ASSERT_TRUE(negative.ok());
  EXPECT_DOUBLE_EQ(negative->value, -3.5e-13);

  auto plain = parse_reading("+12,6,0", 7);
  ASSERT_TRUE(plain.ok());
  EXPECT_DOUBLE_EQ(plain->value, 12.0);
  EXPECT_EQ(plain->range, 6);
}

TEST(ParseReading, RefusesEverythingElseAsRetryableProtocolError) {
  const std::string cases[] = {
      "",                     // nothing
      "1e-7,2",               // two fields
      "1e-7,2,0,0",           // four fields
      "1e-7,2,0,",            // trailing separator
      ",2,0",                 // empty value
      "1e-7,,0",              // empty range
      "1e-7,2,",              // empty flag
      "abc,2,0",              // not a number
      "nan,2,0", "inf,2,0",   // not finite
      "0x1p-3,2,0",           // hex float
      "1e999,2,0",            // overflows a double
      " 1e-7,2,0",            // blanks
      "1e-7 ,2,0", "1e-7,2,0 ", "1e-7, 2,0",
      "1e-7,7,0",             // range past the table (7 ranges: 0..6)
      "1e-7,-1,0",            // negative range
      "1e-7,2.0,0",           // range not an integer
      "1e-7,+2,0",
      "1e-7,2,2", "1e-7,2,yes", "1e-7,2,00",  // flag not 0/1
      "1e-7;2;0",             // wrong separator
      std::string("1e-7,2\x01,0"),  // control byte (garbled)
      std::string("1e-7\0,2,0", 10),  // embedded NUL
      "1.2.3,2,0", "--1,2,0", "1e,2,0", "e5,2,0", ".,2,0",
  };
  for (const std::string& text : cases) {
    auto reading = parse_reading(text, 7);
    ASSERT_FALSE(reading.ok()) << "accepted \"" << text << "\"";
    EXPECT_EQ(reading.error().kind, ErrorKind::protocol);
    EXPECT_TRUE(reading.error().retryable);
    EXPECT_NE(reading.error().message.find("not valid"), std::string::npos);
  }
}

TEST(ParseReading, QuotesTheReplyWithControlBytesEscaped) {
  auto reading = parse_reading(std::string("1e-7\x01,2", 7), 7);
  ASSERT_FALSE(reading.ok());
  EXPECT_NE(reading.error().message.find("\"1e-7\\x01,2\""), std::string::npos)
      << reading.error().message;
}

TEST(ParseReading, NoRangeTableAcceptsNoRange) {
  EXPECT_FALSE(parse_reading("1e-7,0,0", 0).ok());
  EXPECT_TRUE(parse_reading("1e-7,0,0", 1).ok());
}

TEST(ParseRangeList, AcceptsIncreasingPositiveScales) {
  auto scales = parse_range_list("2.000000e-09,2.000000e-08,2e-7");
  ASSERT_TRUE(scales.ok()) << scales.error().describe();
  ASSERT_EQ(scales->size(), 3u);
  EXPECT_DOUBLE_EQ((*scales)[0], 2e-9);
  EXPECT_DOUBLE_EQ((*scales)[2], 2e-7);
}

TEST(ParseRangeList, RefusesBadTables) {
  for (const char* text : {"", "2e-9,", "2e-9,2e-9", "2e-8,2e-9", "-1e-9,2e-9", "0,1", "x",
                           "2e-9, 2e-8"}) {
    auto scales = parse_range_list(text);
    ASSERT_FALSE(scales.ok()) << "accepted \"" << text << "\"";
    EXPECT_EQ(scales.error().kind, ErrorKind::protocol);
  }
}
