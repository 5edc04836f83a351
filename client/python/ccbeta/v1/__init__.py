"""ccbeta.v1: the messages and stubs generated from proto/ccbeta/v1/ccbeta.proto."""
