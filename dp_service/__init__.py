"""dp_service package."""
