"""Lab: the browser lab's controller (one thread owns Taichi; requests in, snapshots out) and `mixerlab serve`."""
