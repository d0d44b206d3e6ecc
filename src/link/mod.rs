//! FSO and RF link-rate models (paper Section II).
