"""Bundled ArduSub-style vehicle simulator. Imports nothing from selfosc_mav: it stands for firmware."""
