"""Formation control: the behaviour-based FC baseline as a controller."""
