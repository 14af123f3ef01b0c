"""gnss subpackage."""
