"""Small fakes for unit tests of SILO's logic (never used by integration tests)."""
