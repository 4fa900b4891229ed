"""What is measured on the map: `mixing`, `volume`, `dynamics`."""
