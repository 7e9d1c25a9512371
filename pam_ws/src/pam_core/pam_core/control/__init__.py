"""Control library: references, feedforward, feedback, observer, PID, ILC, the tracker."""
