// Vite configuration: the build (dist/, hashed assets, no inline scripts for the server's strict
// CSP), the unit tests, and a dev/preview proxy of /api (HTTP and WebSockets) to a running
// msmr-server given by MSMR_API (default http://127.0.0.1:18080). The proxy keeps the browser's
// Host header (no changeOrigin), so the server's WebSocket Origin check sees its own host.
import { defineConfig } from 'vitest/config';

const api = process.env.MSMR_API ?? 'http://127.0.0.1:18080';
const proxy = { '/api': { target: api, ws: true, changeOrigin: false } };

export default defineConfig({
  base: '/',
  build: {
    outDir: 'dist',
    assetsDir: 'assets',
    target: 'es2022',
    sourcemap: false,
    // The server's CSP forbids inline scripts and data: URLs need not be allowed either.
    assetsInlineLimit: 0,
    modulePreload: { polyfill: false },
    reportCompressedSize: true,
  },
  server: { host: '127.0.0.1', port: 5173, proxy },
  preview: { host: '127.0.0.1', port: 4173, proxy },
  test: {
    include: ['tests/**/*.test.ts'],
    environment: 'node',
  },
});
