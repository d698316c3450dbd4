//! Harness for the multi-process tests in `tests/`: finds the workspace's built binaries, gives each test its own
//! iceoryx2 domain, kills every child it started and checks that nothing is left in `/dev/shm`.
