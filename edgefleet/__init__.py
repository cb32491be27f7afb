"""edgefleet: global navigation for fleets of differential-drive robots over Eclipse Zenoh."""

__version__ = "0.1.0"
