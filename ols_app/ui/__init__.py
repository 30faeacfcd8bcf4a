"""The operator console: Qt widgets and windows only; talks to the overview back end and the link."""
