"""Generated protobuf code (scripts/generate_protos.sh); do not edit."""
