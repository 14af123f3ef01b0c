"""comms subpackage."""
