//! The hippo3d simulator. Shares no code with the SLAM; see its own issue.
