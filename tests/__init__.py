"""The test suite, one package per area of the code; shared helpers live in tests.helpers."""
