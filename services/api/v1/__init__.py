"""Generated from ``proto/sagmcs/v1/*.proto`` by ``proto/generate.sh``: do not edit by hand (a test
checks these modules match the .proto files)."""
