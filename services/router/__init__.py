"""The Zenoh router every sgtm process connects to (`sgtm bus`)."""
