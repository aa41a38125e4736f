"""Butler, the experiment recorder, formatting, upload and import: built in the Butler issue."""
