"""plant_service package."""
