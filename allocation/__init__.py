"""allocation layer of rotorftc (see README). Filled by later issues."""
