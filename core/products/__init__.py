"""Products of an adjustment: refined RPCs, orthoimages, check-point accuracy
and the HTML report. Builds on the adjustment's results."""
