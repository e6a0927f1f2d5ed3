# The sample store: SQLite in WAL mode, schema migrations, runs and their state machine, samples,
# events, fits; and the lock that keeps a second goniod off a database.
add_library(gonio_store src/store.cpp src/run_state.cpp src/database_lock.cpp)
target_include_directories(gonio_store PUBLIC include)
target_link_libraries(gonio_store PRIVATE SQLite::SQLite3 gonio_warnings)
